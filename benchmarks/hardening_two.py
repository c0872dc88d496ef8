"""Hardening figures, second round (issue 26): the issue's reproductions, each against a fresh live server (or
command) of this tree and, with --before, of an older tree in a git worktree, alternated; each row says what
the attack got, its seconds and the server's peak memory over it. All traffic on 127.0.0.1.

    python -m benchmarks.hardening_two                          # this tree
    python -m benchmarks.hardening_two --before 41371b1         # and the tree before the round's fixes
    python -m benchmarks.hardening_two --only cache queue       # some rows (names as printed)

The attacks are the issue's at full size unless a row says "scaled" (then the same mechanism, smaller).
"""
from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable, NamedTuple

from benchmarks.server import ROOT, WARM_UP_S, Server, load_average

HONEST_STEPS = 30  # an honest user's PIBT simulation: this many steps at 30 fps asked
FORWARDED = {"WAREHOUSE_TRUST_FORWARDED_FOR": "1"}  # clients told apart by X-Forwarded-For (all are 127.0.0.1)


class Row(NamedTuple):
    name: str
    attack: str
    env: dict  # the server's settings for this row (None: a command, not a server)
    run: Callable  # (Server) -> str, or (root) -> str for a command


# ----------------------------------------------------------------- small pieces

def _client(server: Server, address: str | None = None):
    from gradio_client import Client

    headers = {"X-Forwarded-For": address} if address else None
    return Client(server.url, verbose=False, download_files=False, headers=headers, httpx_kwargs={"timeout": 300})


def _stream(server: Server, address: str | None = None, seed: int = 3, steps: int = HONEST_STEPS,
            patience_s: float = 120) -> tuple:
    """An honest PIBT simulation at 30 fps asked: (the times its messages arrived, its last frame's address).
    Raises TimeoutError if it has not ended after `patience_s` (waiting behind a flood, say)."""
    job = _client(server, address).submit("PIBT planner", 4, "classic", 0, steps, seed, 30, False,
                                          api_name="/simulate")
    times, deadline = [], time.perf_counter() + patience_s
    while not job.done():
        if time.perf_counter() > deadline:
            job.cancel()
            raise TimeoutError(f"no end after {patience_s:.0f} s ({len(times)} messages)")
        arrived = len(job.outputs())
        times += [time.perf_counter()] * (arrived - len(times))
        time.sleep(0.005)
    job.result()  # raises what refused it, if anything did
    outputs = job.outputs()
    times += [time.perf_counter()] * (len(outputs) - len(times))
    images = [shown[0] for shown in outputs if isinstance(shown, (list, tuple)) and isinstance(shown[0], dict)]
    return times, next((image["url"] for image in reversed(images) if image.get("url")), None)


def _honest_fps(server: Server, address: str | None = None) -> str:
    """Frames a second an honest simulation's stream reached, from its second message to its last."""
    try:
        times, _ = _stream(server, address)
    except Exception as err:  # noqa: BLE001  (a refused honest user is what some rows measure)
        return f"refused ({str(err)[:80]})"
    return f"{(len(times) - 2) / (times[-1] - times[1]):.1f} fps" if len(times) > 3 else "no stream"


def _play_upload(server: Server, path: Path, address: str | None = None) -> str:
    """Upload `path` as the model of a fresh session; what the upload box said."""
    from gradio_client import handle_file

    try:
        said = _client(server, address).predict(handle_file(str(path)), api_name="/upload_model")
    except Exception as err:  # noqa: BLE001  (a refusal comes as the client's AppError: its text is the answer)
        return f"Not loaded: {err}"
    return str(said[0] if isinstance(said, (list, tuple)) else said)


def _model(folder: Path, keys: int = 0) -> Path:
    """A small shipped-format model (about 13 KB), or one whose state dict holds `keys` tiny tensors."""
    import torch

    from agents.learners.checkpoint import save_checkpoint
    from agents.learners.networks import make_network

    path = folder / f"model-{keys}.pt"
    save_checkpoint(path, make_network("independent", 2, 13, 16), layout="classic", solver_features=False,
                    training_steps=1)
    if keys:
        payload = torch.load(path, weights_only=True)
        shared = torch.zeros(1)  # one tensor under every key: the pickle names it once, then refers to it
        payload["state_dict"] = {f"k{i}": shared for i in range(keys)}
        torch.save(payload, path)
    return path


def _codes(codes) -> str:
    return ", ".join(f"{code}x{codes.count(code)}" for code in sorted(set(codes)))


def _tracebacks(server: Server) -> int:
    return server.log_text().count("Traceback")


def _command(root: Path, args: list, env: dict | None = None, timeout: int = 120) -> tuple[str, float, float]:
    """Run `python args` in `root`: (its last line or 'killed after N s', seconds, peak MB of the child)."""
    child = ("import resource, runpy, sys; sys.argv = sys.argv[1:];"
             "import atexit; atexit.register(lambda: print('PEAK_KB', resource.getrusage(resource.RUSAGE_SELF)"
             ".ru_maxrss, file=sys.stderr));"
             "runpy.run_module(sys.argv[0], run_name='__main__')")
    start = time.perf_counter()
    try:
        out = subprocess.run([sys.executable, "-c", child, *args], cwd=root, capture_output=True, text=True,
                             timeout=timeout, env={**os.environ, "PYTHONPATH": str(root), **(env or {})})
    except subprocess.TimeoutExpired:
        return f"still running after {timeout} s (killed)", time.perf_counter() - start, float("nan")
    seconds = time.perf_counter() - start
    peak = [line for line in out.stderr.splitlines() if line.startswith("PEAK_KB")]
    said = [line for line in (out.stderr + out.stdout).splitlines() if line.strip() and not line.startswith("PEAK")]
    trace = "a traceback: " if "Traceback" in out.stderr else ""
    return (f"rc {out.returncode}, {trace}{(said or [''])[-1][:110]}", seconds,
            int(peak[-1].split()[1]) / 1024 if peak else float("nan"))


# ----------------------------------------------------------------- the reproductions (servers)

def cache_cap(server: Server) -> str:
    """One POST of 125 files of 8 MB against a 60 MiB cache cap."""
    import httpx

    part = server.folder / "part.bin"
    part.write_bytes(os.urandom(8 * 10**6))
    handles = [open(part, "rb") for _ in range(125)]
    try:
        code = httpx.post(server.url + "gradio_api/upload", timeout=600,
                          files=[("files", (f"p{i}.bin", f)) for i, f in enumerate(handles)]).status_code
    finally:
        for f in handles:
            f.close()
    part.unlink()
    cache = sum(p.stat().st_size for p in (server.folder / "gradio").rglob("*") if p.is_file()) / 2**20
    return f"{code}; cache {cache:,.0f} MiB after (cap 60 MiB, one file 7.6 MiB)"


def queue_flood(server: Server) -> str:
    """A running benchmark, then two addresses x 32 benchmark joins; a third address joins and plays."""
    bench = server.fn_index("benchmark")
    long = [16, "wide", 0, 200, 500, 0, None]
    server.join(bench, long, "running-page")
    codes = [_join_from(server, bench, long, f"flood-{a}-{i}", f"10.0.0.{a}") for a in (1, 2) for i in range(32)]
    third = _join_from(server, bench, [2, "classic", 0, 1, 10, 0, None], "third-page", "10.0.0.3")
    fps = _honest_fps(server, "10.0.0.4")
    return f"flood joins {_codes(codes)}; a third address's join {third}; a fourth's stream {fps}"


def _join_from(server: Server, fn_index: int, data: list, session_hash: str, address: str) -> int:
    import httpx

    return httpx.post(server.url + "gradio_api/queue/join", timeout=30, headers={"X-Forwarded-For": address},
                      json={"data": data, "fn_index": fn_index, "session_hash": session_hash}).status_code


def many_keys(server: Server) -> str:
    """Two uploads at once of a model of 430,000 keys (one tiny tensor under each), an honest stream beside them."""
    path = _model(server.folder, keys=430_000)
    with ThreadPoolExecutor(3) as pool:
        start = time.perf_counter()
        said = [pool.submit(_play_upload, server, path, f"10.0.1.{i}") for i in (1, 2)]
        fps = pool.submit(_honest_fps, server, "10.0.1.9")
        answers = [f.result() for f in said]  # the stream may end before them
        seconds = time.perf_counter() - start
    refused = sum("Not loaded" in a for a in answers)
    return (f"{path.stat().st_size / 2**20:.1f} MB file; {refused} of 2 refused (...{answers[0][-90:]!r}), both answered "
            f"in {seconds:.1f} s; the honest stream {fps.result()}")


def junk_joins(server: Server) -> str:
    """32 queue joins carrying a 20 MB junk field each, behind a running benchmark."""
    import httpx

    bench = server.fn_index("benchmark")
    server.join(bench, [16, "wide", 0, 200, 500, 0, None], "running-page")
    junk = "x" * (20 * 10**6)
    codes = [httpx.post(server.url + "gradio_api/queue/join", timeout=60, json={
        "data": [2, "classic", 0, 1, 10, i, None], "fn_index": bench, "session_hash": f"junk-{i}", "junk": junk}
    ).status_code for i in range(32)]
    return f"{_codes(codes)}; the server at {server.rss_mb():,.0f} MB after"


def benchmark_cap(server: Server) -> str:
    """/benchmark with 1,000 robots x 200 episodes x 500 steps on the fulfilment floor (the cap: 60 s)."""
    start = time.perf_counter()
    job = _client(server).submit(1000, "fulfilment", 0, 200, 500, 0, None, api_name="/benchmark")
    while not job.done() and time.perf_counter() - start < 400:
        time.sleep(0.5)
    held = time.perf_counter() - start
    return f"held the benchmark slot {held:.0f} s" + ("" if job.done() else " (still running: stopped waiting)")


def sessions_with_files(server: Server) -> str:
    """With 30 sessions at most: 30 sessions from one address each upload a 13 KB model; a new visitor plays."""
    path = _model(server.folder)
    said = [_play_upload(server, path, "10.0.2.1") for _ in range(30)]
    try:
        note = _client(server, "10.0.2.2").predict("PIBT planner", 2, "classic", 0, 10, 0, 30, False,
                                                   api_name="/simulate")[2]
        visitor = "served" if "robots on classic" in str(note) else f"answered {str(note)[:80]!r}"
    except Exception as err:  # noqa: BLE001  (the refusal is what this row measures)
        visitor = f"refused ({str(err)[:90]})"
    return f"{sum('Not loaded' not in s for s in said)} of 30 uploads loaded; a new visitor {visitor}"


def bad_joins(server: Server) -> str:
    """Joins naming fn_index 999 or -1, or an empty session_hash, 100 of each: answers and logged tracebacks."""
    import httpx

    simulate = server.fn_index("simulate")
    codes = []
    for _ in range(100):
        for fn_index, page in ((999, "odd"), (-1, "odd"), (simulate, "")):
            codes.append(httpx.post(server.url + "gradio_api/queue/join", timeout=30, json={
                "data": [], "fn_index": fn_index, "session_hash": page}).status_code)
    time.sleep(2)
    return f"{_codes(codes)}; {_tracebacks(server)} tracebacks and {len(server.log_text()):,} bytes logged"


def _malformed(server: Server) -> dict:
    """Requests a careless or hostile client sends, by kind: each a function of the server that sends one."""
    import httpx

    join = server.url + "gradio_api/queue/join"
    simulate = server.fn_index("simulate")
    return {
        "join, not JSON": lambda: httpx.post(join, content=b"{nope", timeout=30),
        "join, data of wrong types": lambda: httpx.post(join, timeout=30, json={
            "data": [["x"], {"a": 1}, None, "y", -1, 1e308, "z", 3], "fn_index": simulate, "session_hash": "bad"}),
        "join, no data": lambda: httpx.post(join, json={"fn_index": simulate, "session_hash": "bad"}, timeout=30),
        "upload, not multipart": lambda: httpx.post(server.url + "gradio_api/upload", content=b"x" * 100, timeout=30,
                                                    headers={"Content-Type": "multipart/form-data; boundary=b"}),
        "file route, outside the cache": lambda: httpx.get(server.url + "gradio_api/file=/etc/passwd", timeout=30),
        "event stream, unknown page": lambda: httpx.get(server.url + "gradio_api/queue/data", timeout=30,
                                                        params={"session_hash": "nobody"}),
        "heartbeat, unknown page": lambda: httpx.get(server.url + "gradio_api/heartbeat/nobody", timeout=1),
    }


def log_flood(server: Server) -> str:
    """Each kind of malformed request 20 times: the lines and tracebacks the server logged for it."""
    import httpx

    said = []
    for kind, send in _malformed(server).items():
        before = server.log_text()
        codes = []
        for _ in range(20):
            try:
                codes.append(send().status_code)
            except httpx.HTTPError as err:  # a stream held open, or closed: it is the log that counts here
                codes.append(type(err).__name__)
        time.sleep(1)
        logged = server.log_text()[len(before):]
        said.append(f"{kind}: {_codes([str(c) for c in codes])}, {logged.count('Traceback')} tracebacks, "
                    f"{len(logged.splitlines())} lines")
    return "\n           " + "\n           ".join(said)


def empty_path(server: Server) -> str:
    """upload_model given a FileData whose path is empty: does the answer name a server folder?"""
    import httpx

    answer = httpx.post(server.url + "gradio_api/queue/join", timeout=30, json={
        "data": [{"path": "", "orig_name": "m.pt", "meta": {"_type": "gradio.FileData"}}, None],
        "fn_index": server.fn_index("upload_model"), "session_hash": "emptypath"})
    if answer.status_code != 200:
        return f"{answer.status_code}: {answer.text[:100]}"
    said = ""
    with httpx.stream("GET", server.url + "gradio_api/queue/data", params={"session_hash": "emptypath"},
                      timeout=30) as stream:
        for line in stream.iter_lines():
            said = line if "process_completed" in line else said
            if said:
                break
    named = str(ROOT) in said or str(server.root) in said
    return f"200, then the event names {'the server folder' if named else 'no server folder'}: {said[-140:]!r}"


def half_open(server: Server) -> str:
    """3,000 sockets each sending part of a request's headers: how many the server still holds 30 s later."""
    sockets = []
    for _ in range(3000):
        s = socket.create_connection(("127.0.0.1", server.port), timeout=10)
        s.sendall(b"GET /config HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        sockets.append(s)
    time.sleep(30)
    held = 0
    for s in sockets:
        s.settimeout(0.01)
        try:
            held += s.recv(1) != b""
        except TimeoutError:
            held += 1
        except OSError:
            pass
        s.close()
    fps = _honest_fps(server)
    return f"{held:,} of 3,000 still held after 30 s; then an honest stream {fps}"


def other_origin(server: Server) -> str:
    """/config asked with Origin http://localhost:9999: may that page read it, and who may frame the app?"""
    import httpx

    answer = httpx.get(server.url + "config", headers={"Origin": "http://localhost:9999"}, timeout=10)
    allowed = answer.headers.get("access-control-allow-origin", "not said")
    framing = answer.headers.get("content-security-policy", "no frame-ancestors")
    return f"Access-Control-Allow-Origin: {allowed}; {framing}"


def age_sweep(server: Server) -> str:
    """Cache files older than 1 s go at a sweep every second: 16 short PIBT simulations from 2 clients; how many
    final frames could still be fetched."""
    import httpx

    def play(i: int) -> int:
        _, last = _stream(server, f"10.0.3.{i % 2}", seed=i, steps=10)
        return httpx.get(last, timeout=30).status_code if last else 0

    with ThreadPoolExecutor(2) as pool:
        codes = list(pool.map(play, range(16)))
    return f"final frames fetched: {_codes(codes)} (0: the run named no frame)"


def sigterm_leftovers(server: Server) -> str:
    """Two trainings running, then SIGTERM: checkpoint files left in the server's folder."""
    from gradio_client import Client

    clients = [Client(server.url, verbose=False, download_files=False) for _ in range(2)]
    jobs = [c.submit(2, "classic", 0, "shared", False, "seconds", 60, 2.5e-3, 0.01, 0, False, api_name="/train")
            for c in clients]
    time.sleep(8)  # both training, each past its first save
    server.process.terminate()
    server.process.wait(timeout=60)
    time.sleep(2)  # a training thread's final save would land now
    left = [p for p in server.folder.rglob("*.pt") if "gradio" not in p.parts]
    del jobs
    return f"{len(left)} checkpoint files ({sum(p.stat().st_size for p in left) / 1024:,.0f} KB) left after SIGTERM"


# ----------------------------------------------------------------- the reproductions (commands)

def grid_product(root: Path) -> str:
    values = lambda n, scale: ",".join(f"{scale * (i + 1):.8g}" for i in range(n))  # noqa: E731
    args = ["agents.experiments.sweep", "--serial", "--out", tempfile.mkdtemp(prefix="grid-"), "--grid",
            f"lr={values(1000, 1e-6)}", f"gamma={values(999, 1e-4)}", f"clip={values(100, 1e-3)}"]
    return "%s | %.1f s, peak %.0f MB" % _command(root, args, timeout=300)


def ray_unreachable(root: Path) -> str:
    args = ["agents.experiments.sweep", "--out", tempfile.mkdtemp(prefix="ray-"), "--set", "n_robots=2",
            "total_timesteps=1600"]
    return "%s | %.1f s, peak %.0f MB" % _command(root, args, env={"RAY_ADDRESS": "127.0.0.1:1"}, timeout=120)


def out_at_dev_full(root: Path) -> str:
    args = ["agents.experiments.sweep", "--serial", "--out", "/dev/full", "--set", "n_robots=2",
            "total_timesteps=1600"]
    return "%s | %.1f s, peak %.0f MB" % _command(root, args, timeout=300)


ROWS = [
    Row("cache", "one POST of 125 x 8 MB files, cache cap 60 MiB", {"WAREHOUSE_MAX_CACHE_BYTES": "62914560"},
        cache_cap),
    Row("queue", "2 addresses x 32 benchmark joins behind a running one", FORWARDED, queue_flood),
    Row("keys", "2 uploads at once of a model of 430,000 keys", FORWARDED, many_keys),
    Row("junk", "32 joins with a 20 MB junk field", {}, junk_joins),
    Row("bench", "/benchmark 1,000 robots x 200 episodes x 500 steps", {}, benchmark_cap),
    Row("sessions", "a 30-session server: 30 sessions upload a model, a new visitor",
        {**FORWARDED, "WAREHOUSE_MAX_SESSIONS": "30"}, sessions_with_files),
    Row("grid", "sweep --grid of 1000 x 999 x 100 values", None, grid_product),
    Row("ray", "RAY_ADDRESS=127.0.0.1:1, a sweep", None, ray_unreachable),
    Row("sigterm", "2 trainings, then SIGTERM", {}, sigterm_leftovers),
    Row("joins", "joins naming fn_index 999, -1, or no page (100 each)", {}, bad_joins),
    Row("path", "upload_model with an empty FileData path", {}, empty_path),
    Row("logs", "seven kinds of malformed request, 20 of each", {}, log_flood),
    Row("headers", "3,000 sockets with partial headers", {}, half_open),
    Row("out", "sweep --out /dev/full", None, out_at_dev_full),
    Row("origin", "Origin: http://localhost:9999", {}, other_origin),
    Row("age", "cache max age 1 s, a sweep each second, 16 simulations",
        {**FORWARDED, "WAREHOUSE_CACHE_MAX_AGE_SECONDS": "1", "WAREHOUSE_CACHE_SWEEP_SECONDS": "1"}, age_sweep),
]


def measure(row: Row, root: Path) -> tuple[str, float, float]:
    """(what the attack got, seconds, peak MB of the server or the command)."""
    if row.env is None:
        said = row.run(root)
        return said, float("nan"), float("nan")  # the command's own seconds and peak are in its text
    with Server(root, **row.env) as server:
        time.sleep(WARM_UP_S)
        server.forget_peak()
        start = time.perf_counter()
        said = row.run(server)
        seconds = time.perf_counter() - start
        peak = server.peak_mb() if server.process.poll() is None else float("nan")
    return said, seconds, peak


def worktree(rev: str) -> Path:
    """A git worktree of `rev` beside the repository's temp folders (made once, reused)."""
    path = Path(tempfile.gettempdir()) / f"warehouse-{rev}"
    if not path.exists():
        subprocess.run(["git", "worktree", "add", "--detach", str(path), rev], cwd=ROOT, check=True,
                       capture_output=True)
    return path


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--before", metavar="REV", help="also measure the tree at this commit, alternated")
    parser.add_argument("--only", nargs="+", choices=[row.name for row in ROWS], help="these rows only")
    args = parser.parse_args(argv)
    trees = ([("before", worktree(args.before))] if args.before else []) + [("after", ROOT)]
    print(f"hardening, round two; trees: {', '.join(f'{n} {p}' for n, p in trees)}; {load_average()}", flush=True)
    for row in ROWS:
        if args.only and row.name not in args.only:
            continue
        print(f"\n{row.name}: {row.attack}", flush=True)
        for tree, root in trees:
            try:
                said, seconds, peak = measure(row, root)
            except Exception as err:  # noqa: BLE001  (a row that broke is said, and the next one runs)
                said, seconds, peak = f"the row failed: {type(err).__name__}: {str(err)[:120]}", float("nan"), \
                    float("nan")
            print(f"  {tree:6s} {seconds:7.1f} s  peak {peak:7,.0f} MB  {said}  ({load_average()})", flush=True)


if __name__ == "__main__":
    main()
