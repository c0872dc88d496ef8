"""Hardening figures (issue 15), all traffic on 127.0.0.1: what hostile model files cost to refuse, whether
a flood of fake sessions deletes real users' models, and how honest users fare beside a hostile client.

    python -m benchmarks.hardening bombs            # each hostile file: refused?, seconds, peak extra MB
    python -m benchmarks.hardening flood            # 8 users train, 2,000 fake sessions, who still has a model
    python -m benchmarks.hardening load             # 8 honest sessions alone, then beside a hostile client
"""
from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from benchmarks.server import ROOT, WARM_UP_S, Server, load_average

BOMB_GB = 7.3  # the reported decompression bomb: 7.3 GB of zeros in a 7.3 MB file


# ----------------------------------------------------------------- hostile model files

def _payload(tmp: Path, change) -> Path:
    import torch

    from agents.learners.checkpoint import save_checkpoint
    from agents.learners.networks import make_network

    good = tmp / "good.pt"
    save_checkpoint(good, make_network("independent", 2, 13, 16), layout="classic", solver_features=False,
                    training_steps=1)
    payload = torch.load(good, weights_only=True)
    change(payload)
    path = tmp / "bad.pt"
    torch.save(payload, path)
    return path


def _metadata(**changes):
    def change(payload):
        payload["state_dict"] = {}
        payload["metadata"].update(changes)
    return change


def _weights(key, make):
    return lambda payload: payload["state_dict"].__setitem__(key, make())


def _zero_bomb(tmp: Path, gigabytes: float = BOMB_GB) -> Path:
    """A torch archive whose one data member is `gigabytes` of zeros, deflated (streamed: never in memory)."""
    import torch

    raw = io.BytesIO()
    torch.save({"metadata": {}, "state_dict": {"w": torch.zeros(1)}}, raw)
    path = tmp / "bomb.pt"
    chunk = bytes(64 * 2**20)
    with zipfile.ZipFile(io.BytesIO(raw.getvalue())) as source, \
            zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as target:
        for member in source.infolist():
            if member.filename.endswith("/data/0"):
                with target.open(member.filename, "w", force_zip64=True) as out:
                    for _ in range(int(gigabytes * 2**30 / len(chunk))):
                        out.write(chunk)
            else:
                target.writestr(member.filename, source.read(member))
    return path


def _bombs(tmp: Path) -> dict:
    import torch
    return {
        "independent, 300,000 robots (1.5 KB)": lambda: _payload(tmp, _metadata(n_robots=300_000)),
        "independent, 10^5 robots": lambda: _payload(tmp, _metadata(n_robots=10**5)),
        "team-obs, 10^6 robots": lambda: _payload(tmp, _metadata(arch="team-obs", n_robots=10**6)),
        "team-obs, 1,000 robots x 1,024 wide": lambda: _payload(tmp, _metadata(arch="team-obs", n_robots=1000,
                                                                                hidden=1024)),
        "hidden = 2^62": lambda: _payload(tmp, _metadata(hidden=2**62)),
        "n_robots = 2^64": lambda: _payload(tmp, _metadata(n_robots=2**64)),
        "sparse weights": lambda: _payload(tmp, _weights("actor.0.bias", lambda: torch.zeros(2, 1, 16).to_sparse())),
        "float64 weights of 1e300": lambda: _payload(tmp, _weights(
            "actor.0.bias", lambda: torch.full((2, 1, 16), 1e300, dtype=torch.float64))),
        f"{BOMB_GB} GB of zeros deflated": lambda: _zero_bomb(tmp),
    }


CHILD = """
import json, resource, sys, time
from agents.learners.checkpoint import CheckpointError, load_checkpoint
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
start = time.perf_counter()
try:
    load_checkpoint(sys.argv[1]); said = "ACCEPTED"
except CheckpointError as err:
    said = str(err).split(": ", 1)[-1][:110]
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"s": time.perf_counter() - start, "said": said, "extra_mb": (peak - before) / 1024,
                  "peak_mb": peak / 1024}))
"""


def bombs() -> None:
    print(f"hostile model files through agents.learners.checkpoint.load_checkpoint, each in a fresh process; {load_average()}")
    print(f"  {'file':40s} {'size':>10s} {'refused in':>10s} {'peak MB':>8s} {'+MB':>5s}  message")
    with tempfile.TemporaryDirectory() as folder:
        for name, build in _bombs(Path(folder)).items():
            path = build()
            out = subprocess.run([sys.executable, "-c", CHILD, str(path)], cwd=ROOT, capture_output=True, text=True,
                                 env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=600)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"  {name:40s} {path.stat().st_size:>10,} {row['s']:>9.3f}s {row['peak_mb']:>8.0f} "
                  f"{row['extra_mb']:>5.1f}  {row['said']}")


# ----------------------------------------------------------------- a live server

def _user_trains(url: str):
    from gradio_client import Client

    c = Client(url, verbose=False, download_files=False)
    c.predict(2, "classic", 0, "shared", False, "timesteps", 4000, 2.5e-3, 0.01, 0, False, api_name="/train")
    return c


def _model_plays(c) -> bool:
    try:
        note = c.predict("IPPO (this session)", 2, "classic", 0, 10, 0, 30, False, api_name="/simulate")[2]
    except Exception:  # noqa: BLE001  (a refused or failed request: the model is not there)
        return False
    return "model" in note and "could not" not in note and "train one" not in note.lower()


def flood(fakes: int = 2000) -> None:
    with Server() as server:
        with ThreadPoolExecutor(8) as pool:
            users = list(pool.map(lambda _: _user_trains(server.url), range(8)))
        print(f"8 users trained a model; server {server.rss_mb():.0f} MB resident, {server.disk_mb():.1f} MB on disk")
        stop = server.fn_index("stop_training")
        start = time.perf_counter()
        codes = [server.join(stop, [None], f"fake-{i}") for i in range(fakes)]
        seconds = time.perf_counter() - start
        time.sleep(2)
        alive = sum(map(_model_plays, users))
        print(f"{fakes:,} fake sessions (stop_training, each a fresh session hash) in {seconds:.1f} s, "
              f"{codes.count(200):,} accepted by the queue")
        print(f"real users whose model still plays: {alive} of 8; server {server.rss_mb():.0f} MB resident, "
              f"{server.disk_mb():.1f} MB on disk; {load_average()}")


def _honest(url: str, index: int) -> float:
    """One honest user: a 30-step PIBT simulation at 30 fps; seconds until its last frame."""
    from gradio_client import Client

    c = Client(url, verbose=False, download_files=False)
    start = time.perf_counter()
    c.predict("PIBT planner", 2 + index % 7, "classic", 0, 30, index, 30, False, api_name="/simulate")
    return time.perf_counter() - start


def _hostile(server: Server, bomb: Path, stop: threading.Event, tally: dict) -> None:
    """One client that queues benchmarks from one page and from fresh pages, uploads a bomb, knocks on /run."""
    import httpx

    bench = server.fn_index("benchmark")
    n = 0
    while not stop.is_set():
        n += 1
        for hash_ in ("hostile-page", f"hostile-{n}"):
            code = server.join(bench, [16, "wide", 0, 200, 500, n, None], hash_)
            tally[f"bench {code}"] = tally.get(f"bench {code}", 0) + 1
        code = httpx.post(server.url + "gradio_api/run/benchmark", json={"data": [2, "classic", 0, 1, 10, 0, None]},
                          timeout=30).status_code
        tally[f"run {code}"] = tally.get(f"run {code}", 0) + 1
        with open(bomb, "rb") as f:
            up = httpx.post(server.url + "gradio_api/upload", files={"files": ("bomb.pt", f)}, timeout=60)
        if up.status_code == 200:
            path = up.json()[0]
            server.join(server.fn_index("upload_model"), [{"path": path, "meta": {"_type": "gradio.FileData"}}, None],
                        f"hostile-up-{n}")
        tally[f"upload {up.status_code}"] = tally.get(f"upload {up.status_code}", 0) + 1
        time.sleep(0.2)


def load(rounds: int = 3) -> None:
    """Honest latency alone and beside a hostile client, alternated, each on a fresh server (the hostile
    client's queued benchmarks would otherwise still run in the next 'alone' round)."""
    bomb_folder = Path(tempfile.mkdtemp(prefix="hardening-bomb-"))
    bomb = _zero_bomb(bomb_folder, gigabytes=1.0)
    medians = {False: [], True: []}
    for r in range(rounds):
        for hostile in (False, True):
            # every client here comes from 127.0.0.1: the per-address cap on new sessions would hold back the
            # honest ones
            with Server(WAREHOUSE_MAX_NEW_SESSIONS_PER_MINUTE="100000") as server:
                stop, tally = threading.Event(), {}
                attacker = threading.Thread(target=_hostile, args=(server, bomb, stop, tally), daemon=True)
                time.sleep(WARM_UP_S)  # the server loads torch and the models after it starts serving
                if hostile:
                    attacker.start()
                    time.sleep(3)
                with ThreadPoolExecutor(8) as pool:
                    seconds = list(pool.map(lambda i: _honest(server.url, i), range(8)))
                stop.set()
                attacker.join(timeout=120) if hostile else None
                medians[hostile].append(statistics.median(seconds))
                print(f"round {r + 1} {'beside a hostile client' if hostile else 'alone':24s} honest median "
                      f"{medians[hostile][-1]:.2f} s (max {max(seconds):.2f}); hostile requests {tally or '-'}; "
                      f"server {server.rss_mb():.0f} MB; {load_average()}", flush=True)
    shutil.rmtree(bomb_folder, ignore_errors=True)
    alone, beside = statistics.median(medians[False]), statistics.median(medians[True])
    print(f"median of the rounds: alone {alone:.2f} s, beside a hostile client {beside:.2f} s ({beside / alone:.2f}x)")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("part", choices=("bombs", "flood", "load"))
    args = parser.parse_args(argv)
    {"bombs": bombs, "flood": flood, "load": load}[args.part]()


if __name__ == "__main__":
    main()
