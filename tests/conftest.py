"""Fixtures and helpers shared by the test files that exercise the app (handlers, live server, clients)."""
import os

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # before gradio is imported
os.environ.setdefault("HF_HUB_OFFLINE", "1")  # gradio_client would otherwise ask the Hub about the app
# every test client comes from 127.0.0.1: the per-address cap on new sessions is tested on its own store
os.environ.setdefault("WAREHOUSE_MAX_NEW_SESSIONS_PER_MINUTE", "1000000")
# torch on one thread in every test, before torch is imported: OpenMP threads busy-wait, and two of them on a
# busy 2-core CI machine slowed PPO tenfold (a test sets its own count where threads are what it checks)
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # Ray would report usage to its makers: nothing calls out

import contextlib
import socket
import time
from pathlib import Path

import pytest

FAST_RUNS = dict(n_envs=8, rollout_steps=100, minibatches=2, epochs=1)  # ~0.05 s an update


@pytest.fixture(scope="module")
def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tiny_checkpoint(path: Path, arch: str = "independent", n_robots: int = 2) -> Path:
    """A real (untrained) checkpoint file, made in a fraction of a second."""
    from agents.learners.trainer import TrainConfig, Trainer

    Trainer(TrainConfig(n_robots=n_robots, arch=arch, n_envs=4, rollout_steps=10, minibatches=1, epochs=1)).save(path)
    return path


@pytest.fixture(scope="session")
def shipped_dir(tmp_path_factory):
    """A checkpoint folder like assets/checkpoints/ with an independent 2-robot model and a shared one."""
    folder = tmp_path_factory.mktemp("checkpoints")
    tiny_checkpoint(folder / "ippo-classic-2.pt")
    tiny_checkpoint(folder / "shared-classic.pt", arch="shared")
    return folder


@pytest.fixture
def no_shipped(monkeypatch, tmp_path):
    """A server with no shipped models (settings.CHECKPOINT_DIR an empty folder): the tabs offer the baselines
    and the session's own models only."""
    from appkit import settings

    folder = tmp_path / "none"
    folder.mkdir()
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", folder)
    return folder


def copy_view_models(folder: Path) -> Path:
    """Copy the shipped view models (trained on their own and through the shield) and the arena's learned guide into
    `folder`."""
    import shutil

    from agents.policies import SHIELD_CHECKPOINT, VIEW_CHECKPOINT, shipped_checkpoint

    for path in (VIEW_CHECKPOINT, SHIELD_CHECKPOINT, shipped_checkpoint("guide")):
        shutil.copyfile(path, folder / path.name)
    return folder


@contextlib.contextmanager
def serve_app(checkpoint_dir: Path, port: int, training_slots: int = 2, **launch_overrides):
    """The app served in this process (fast training runs, `training_slots` slots); yields its URL."""
    from appkit import settings
    from appkit.server.slots import Slots
    from appkit.tabs import training
    from appkit.ui import build_demo, launch_kwargs

    old = settings.CHECKPOINT_DIR, training.RUN_DEFAULTS, training.SLOTS
    settings.CHECKPOINT_DIR, training.RUN_DEFAULTS = checkpoint_dir, FAST_RUNS
    training.SLOTS = Slots(training_slots)
    demo = build_demo()
    try:
        _, url, _ = demo.launch(prevent_thread_lock=True,
                                **launch_kwargs(server_port=port, quiet=True, **launch_overrides))
        yield url
    finally:
        demo.close()
        settings.CHECKPOINT_DIR, training.RUN_DEFAULTS, training.SLOTS = old


def wait_until_served(url: str, process, log: Path, seconds: float = 90) -> None:
    """Return once `url` answers 200; else kill the server `process` and fail with the end of its log."""
    import httpx

    deadline = time.time() + seconds
    while time.time() < deadline:
        try:
            if httpx.get(url, timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            time.sleep(0.2)
    process.kill()
    raise AssertionError(f"the app did not start: {log.read_text()[-2000:]}")


# gradio_client posts uploads with httpx's 5 s default: a busy machine (load 6) once answered a refused upload later
CLIENT_HTTP = {"timeout": 120}


def client(url, **kwargs):
    """A gradio_client session of its own (its own gr.State on the server), patient with a busy machine."""
    from gradio_client import Client

    return Client(url, verbose=False, httpx_kwargs=dict(CLIENT_HTTP), **kwargs)


def sim_args(**overrides) -> dict:
    """Keyword arguments of a good /simulate request."""
    args = dict(strategy="PIBT planner", robots=4, layout="classic", map_seed=0, steps=15, seed=0, fps=10)
    return {**args, **overrides}


def train_args(**overrides) -> dict:
    """Keyword arguments of a good /train request."""
    args = dict(robots=2, layout="classic", map_seed=0, arch="independent IPPO", solver_features=False,
                budget_kind="seconds", budget=60, lr=2.5e-3, entropy=0.01, seed=0)
    return {**args, **overrides}


def read_records(job, count, timeout=30.0):
    """Wait for `count` metric records of a train job; returns them."""
    deadline = time.time() + timeout
    records = []
    while time.time() < deadline:
        records = [o[5] for o in job.outputs() if isinstance(o[5], dict)]
        if len(records) >= count:
            return records
        time.sleep(0.05)
    raise AssertionError(f"only {len(records)} records after {timeout} s: {job.outputs()[-1:]}")


def wait_done(job, timeout=30.0) -> None:
    """Wait until a gradio_client job has finished (or fail)."""
    deadline = time.time() + timeout
    while not job.done() and time.time() < deadline:
        time.sleep(0.05)
    assert job.done(), f"job still running after {timeout} s: {job.outputs()[-1:]}"


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray for the tests of one module (2 CPUs, no dashboard), its workers finding the project."""
    ray = pytest.importorskip("ray")
    from agents.experiments.sweep import stay_on_loopback

    stay_on_loopback()  # as the project's own Ray: every server on 127.0.0.1
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).resolve().parents[1]), "OMP_NUM_THREADS": "1"}})
    yield ray
    ray.shutdown()
