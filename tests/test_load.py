"""Load: 8 gradio_client sessions simulate and train at once against `python app.py` in its own process.

Each session must get its own results (its seed's episode, its robot count's model), no more trainings
than the cap may run at once (the others are told their place in line), every run ends at the server's
time cap, and after the sessions leave the server's memory must come back near where it started.
Run with -s for the figures: sessions held at once, request latencies, memory before/during/after.
"""
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from conftest import client, tiny_checkpoint, wait_until_served

from agents.learners.checkpoint import load_checkpoint
from agents.planning.planner import PIBTPolicy
from appkit.server.cache import GRACE_S
from warehouse.engine import Engine, WorldConfig

pytestmark = pytest.mark.slow  # eight sessions against a live server

ROOT = Path(__file__).resolve().parents[1]
SESSIONS = 8
TRAINING_CAP = 2
TRAIN_SECONDS = 2  # the server's cap per run; every client asks for far more
SIM_STEPS = 20
CACHE_MAX_AGE_S = 6  # every second, the server sweeps the files of its Gradio cache older than this
LEAVE_S = 3.0  # after the clients close: time for the server to see them go
RSS_MARGIN_MB = 150  # after the sessions leave, over the warmed-up baseline (measured: see the printed figures)

# the server, instrumented from outside the app: how many trainer updates run at the same moment, and how
# many sessions the app holds, sampled into a JSON file the test reads
SERVER = """
import json, os, sys, threading, time
sys.path.insert(0, os.getcwd())
import app
from agents.learners.trainer import Trainer
from appkit.server import session
from appkit.tabs import simulation

import weakref

lock, stats = threading.Lock(), {"training_now": 0, "training_max": 0, "sessions_max": 0, "simulating_max": 0}
real_step, real_init, trainers = Trainer.train_step, Trainer.__init__, weakref.WeakSet()

def tracked_init(self, *args, **kwargs):
    real_init(self, *args, **kwargs)
    trainers.add(self)

def counted_step(self):
    with lock:
        stats["training_now"] += 1
        stats["training_max"] = max(stats["training_max"], stats["training_now"])
    try:
        return real_step(self)
    finally:
        with lock:
            stats["training_now"] -= 1

def report(path):
    while True:
        with lock:
            stats["sessions_now"] = session.live_sessions()
            stats["trainers_alive"] = len(trainers)
            stats["sessions_max"] = max(stats["sessions_max"], stats["sessions_now"])
            stats["simulating_max"] = max(stats["simulating_max"], simulation.SLOTS.running)
            text = json.dumps(stats)
        with open(path + ".tmp", "w") as f:
            f.write(text)
        os.replace(path + ".tmp", path)
        time.sleep(0.05)

Trainer.train_step, Trainer.__init__ = counted_step, tracked_init
threading.Thread(target=report, args=(sys.argv[1],), daemon=True).start()
app.main()
"""


def rss_mb(pid: int) -> float:
    """Resident memory of a process, from /proc/PID/status."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def expected_deliveries(robots: int, seed: int, steps: int) -> int:
    """What the app's episode must show: PIBT with this seed, played here."""
    engine = Engine(WorldConfig(n_robots=robots, layout="classic", max_steps=steps), n_envs=1, seed=seed,
                    auto_reset=False)
    policy = PIBTPolicy(seed)
    for _ in range(steps):
        engine.step(policy.act(engine))
    return int(engine.episode["deliveries"][0])


@pytest.fixture(scope="module")
def server(tmp_path_factory, free_port):
    folder = tmp_path_factory.mktemp("load")
    models = folder / "checkpoints"
    models.mkdir()
    tiny_checkpoint(models / "shared-classic.pt", arch="shared")
    stats = folder / "stats.json"
    env = {**os.environ, "GRADIO_SERVER_PORT": str(free_port), "GRADIO_ANALYTICS_ENABLED": "False",
           "HF_HUB_OFFLINE": "1", "GRADIO_TEMP_DIR": str(folder / "gradio"), "WAREHOUSE_CHECKPOINT_DIR": str(models),
           "WAREHOUSE_MAX_TRAININGS": str(TRAINING_CAP), "WAREHOUSE_MAX_TRAIN_SECONDS": str(TRAIN_SECONDS),
           "WAREHOUSE_TRAIN_THREADS": "1", "TMPDIR": str(folder),
           # Gradio drops a closed session's state 1 s after it leaves (not an hour): the whole release is seen
           "GRADIO_IS_E2E_TEST": "1", "WAREHOUSE_CACHE_SWEEP_SECONDS": "1",
           "WAREHOUSE_CACHE_MAX_AGE_SECONDS": str(CACHE_MAX_AGE_S)}
    process = subprocess.Popen([sys.executable, "-c", SERVER, str(stats)], cwd=ROOT, env=env,
                               stdout=subprocess.DEVNULL, stderr=open(folder / "server.log", "w"))
    url = f"http://127.0.0.1:{free_port}/"
    wait_until_served(url, process, folder / "server.log")
    yield {"url": url, "pid": process.pid, "stats": stats, "folder": folder}
    process.terminate()
    process.wait(timeout=30)


def session_run(url: str, index: int, out: dict) -> None:
    """One user: a simulation with its own seed and robot count, then a training run, then its model plays."""
    robots, seed = 2 + index % 7, 100 + index
    c = client(url, download_files=False)
    try:
        start = time.perf_counter()
        sim = c.predict("PIBT planner", robots, "classic", 0, SIM_STEPS, seed, 30, api_name="/simulate")
        out["simulate_s"] = time.perf_counter() - start
        out["summary"] = dict(zip(sim[3]["headers"], sim[3]["data"][0]))
        start = time.perf_counter()
        job = c.submit(robots=2 + index % 3, layout="classic", map_seed=0, arch="independent IPPO",
                       solver_features=False, budget_kind="timesteps", budget=10_000_000, lr=2.5e-3, entropy=0.01,
                       seed=seed, api_name="/train")
        outputs = list(job)  # everything streamed, to the end of the run
        statuses = [status_text(o[0]) for o in outputs]
        # each update's wall time, from the raw metrics shown (an update coalesced into the next is not seen)
        out["walls"] = sorted({o[5]["wall_time"] for o in outputs if isinstance(o[5], dict) and "wall_time" in o[5]})
        out["train_s"] = time.perf_counter() - start
        out["statuses"], final = statuses, job.outputs()[-1]
        served = final[7].get("value", final[7])  # an update of the Download button, holding the file
        out["model"] = load_model_from(served["url"], out)
        start = time.perf_counter()
        played = c.predict(settings_strategy(), 4, "classic", 0, 10, seed, 30, api_name="/simulate")
        out["replay_s"] = time.perf_counter() - start
        out["replay_note"] = played[2]
    except Exception as err:  # noqa: BLE001  (reported by the test with the session's number)
        out["error"] = f"{type(err).__name__}: {err}"
    finally:
        c.close()


def status_text(status) -> str:
    """The status line streamed: a string, or an update of the Markdown that holds it."""
    return (status.get("value") or "") if isinstance(status, dict) else status


def settings_strategy() -> str:
    from appkit.settings import SESSION_STRATEGY

    return SESSION_STRATEGY


def load_model_from(file_url: str, out: dict) -> dict:
    """The metadata of the model the Download button serves."""
    path = Path(out.setdefault("dir", "")) / "model.pt"
    path.write_bytes(httpx.get(file_url, timeout=30).content)
    return load_checkpoint(path)[1]


def cache_files(folder: Path) -> list[tuple[Path, os.stat_result]]:
    """The files of the server's Gradio cache with their stats, read while the server's sweep may be removing
    some (a file or folder gone between listing and reading is skipped, not an error)."""
    found = []
    for where, _, names in os.walk(folder / "gradio"):  # os.walk skips a folder that vanished under it
        for name in names:
            try:
                found.append((Path(where) / name, (Path(where) / name).stat()))
            except FileNotFoundError:
                continue
    return found


def cache_mb(folder: Path) -> float:
    """Size of the server's Gradio cache (streamed frames, GIFs, downloads, uploads)."""
    return sum(stat.st_size for _, stat in cache_files(folder)) / 2**20


def stale_files(folder: Path, since: float) -> list[Path]:
    """Cache files written since `since` (the load's start) that a sweep should have removed by now."""
    cutoff = time.time() - max(CACHE_MAX_AGE_S, GRACE_S) - 2  # two sweeps of slack (the grace: files in flight)
    return [path for path, stat in cache_files(folder) if since <= stat.st_mtime < cutoff]


def wait_for_release(server: dict, since: float, timeout: float) -> dict:
    """The server's stats once every session has gone and its cache files are swept (or the timeout passed)."""
    deadline = time.time() + timeout
    while True:
        stats = json.loads(server["stats"].read_text())
        gone = stats["sessions_now"] == 0 and not list(server["folder"].glob("warehouse-session-*"))
        if (gone and not stale_files(server["folder"], since)) or time.time() > deadline:
            return stats
        time.sleep(0.25)


def one_round(url: str, pid: int, folder: Path) -> tuple[list[dict], float, float]:
    """SESSIONS users at once, each in its own thread; returns (their results, the wall time, the peak RSS)."""
    results = [{"dir": str(folder / f"s{i}")} for i in range(SESSIONS)]
    for r in results:
        Path(r["dir"]).mkdir(parents=True)
    peak, sampling = [rss_mb(pid)], threading.Event()

    def sample():
        while not sampling.wait(0.1):
            peak.append(rss_mb(pid))
    sampler = threading.Thread(target=sample)
    sampler.start()
    users = [threading.Thread(target=session_run, args=(url, i, results[i])) for i in range(SESSIONS)]
    start = time.perf_counter()
    for user in users:
        user.start()
    for user in users:
        user.join(timeout=120)
    wall = time.perf_counter() - start
    sampling.set()
    sampler.join()
    return results, wall, max(peak)


def check_results(results: list[dict]) -> int:
    """Each session got its own episode and its own model, within the time cap; returns how many waited in line."""
    errors = [f"session {i}: {r['error']}" for i, r in enumerate(results) if "error" in r]
    assert not errors, errors
    for i, r in enumerate(results):
        robots, seed = 2 + i % 7, 100 + i
        assert r["summary"]["seed"] == seed and r["summary"]["robots"] == robots
        assert r["summary"]["deliveries"] == expected_deliveries(robots, seed, SIM_STEPS)
        assert r["model"]["n_robots"] == 2 + i % 3 and r["model"]["train_config"]["seed"] == seed
        assert r["statuses"][-1].startswith("Done after") and "Model kept" in r["statuses"][-1]
        # asked for 10 M timesteps, the time cap ended it: the run stops after the update in progress at the cap,
        # so every update but the last ended before it (one update under this load took up to ~5 s on CI)
        seconds = float(r["statuses"][-1].split("after ")[1].split(" s")[0])
        walls = r["walls"]
        assert walls and walls[-1] == pytest.approx(seconds, abs=0.05) and seconds >= TRAIN_SECONDS
        assert all(w < TRAIN_SECONDS for w in walls[:-1]), walls
        assert seconds < TRAIN_SECONDS + 60  # and the last one is an update, not minutes (bounded, generous)
        assert f"{r['model']['training_steps']:,} training steps" in r["replay_note"]
    return sum(any(s.startswith("Waiting for a training slot") for s in r["statuses"]) for r in results)


def test_eight_sessions_at_once_get_their_own_results_under_the_caps(server, tmp_path):
    pid, url = server["pid"], server["url"]
    warm = client(url, download_files=False)  # torch, the models, the caches: before the baseline
    warm.predict("PIBT planner", 4, "classic", 0, 10, 0, 30, api_name="/simulate")
    warm.predict(robots=2, layout="classic", map_seed=0, arch="independent IPPO", solver_features=False,
                 budget_kind="timesteps", budget=6400, lr=2.5e-3, entropy=0.01, seed=0, api_name="/train")
    warm.close()
    time.sleep(1.0)
    before, load_start = rss_mb(pid), time.time()
    results, wall, during = one_round(url, pid, tmp_path / "first")
    time.sleep(LEAVE_S)  # the closed sessions' heartbeats end, their unload runs, their trainers are dropped
    after = rss_mb(pid)
    waited = check_results(results)
    again, _, during_again = one_round(url, pid, tmp_path / "second")  # churn: 8 more users come and go
    check_results(again)
    peak_stats, cache_peak = json.loads(server["stats"].read_text()), cache_mb(server["folder"])
    stats = wait_for_release(server, load_start, timeout=CACHE_MAX_AGE_S + 12)
    after_again = rss_mb(pid)
    folders = list(server["folder"].glob("warehouse-session-*"))
    assert stats["sessions_now"] == 0 and stats["trainers_alive"] == 0 and not folders, (stats, folders)
    stats = {**stats, "sessions_max": peak_stats["sessions_max"]}

    assert stats["training_max"] == TRAINING_CAP  # the cap was reached, and never passed
    assert waited >= SESSIONS - TRAINING_CAP - 2  # nearly everyone else was told their place in line
    assert stats["sessions_max"] >= SESSIONS
    assert after - before < RSS_MARGIN_MB, (before, during, after)
    assert after_again - before < RSS_MARGIN_MB, (before, after, after_again)  # bounded: churn does not add up

    latencies = {key: [r[key] for r in results + again] for key in ("simulate_s", "train_s", "replay_s")}
    cache_after, stale = cache_mb(server["folder"]), stale_files(server["folder"], load_start)
    assert not stale, stale[:5]  # swept: the gone sessions' frames and downloads (the page's own pictures stay)
    print(f"\nload test: {SESSIONS} sessions at once, twice; {stats['sessions_max']} held by the server at most; "
          f"first round {wall:.1f} s wall")
    for key, values in latencies.items():
        print(f"  {key:<11} median {statistics.median(values):5.2f} s   max {max(values):5.2f} s   (n={len(values)})")
    print(f"  trainings at once: at most {stats['training_max']} (cap {TRAINING_CAP}); {waited} of {SESSIONS} "
          f"sessions were told their place in line; simulations at once: at most {stats['simulating_max']}")
    print(f"  server RSS: {before:.0f} MiB before, {during:.0f} MiB at most during, {after:.0f} MiB after "
          f"(+{after - before:.0f} MiB); second round {during_again:.0f} MiB during, {after_again:.0f} MiB after "
          f"(+{after_again - before:.0f} MiB; bound {RSS_MARGIN_MB})")
    print(f"  after they left: {stats['sessions_now']} sessions, {stats['trainers_alive']} trainers, "
          f"{len(folders)} session folders left; Gradio cache {cache_peak:.1f} MiB at the end of the load, "
          f"{cache_after:.1f} MiB once swept (what is left: younger than {max(CACHE_MAX_AGE_S, GRACE_S)} s, or the page's own)")
