"""Sweeps (issue 12): the trials of a sweep and their refusals before Ray starts, a trainer's resumable state, and
on a local Ray (num_cpus=2) a sweep end to end, the same curve as the serial path, a killed trial resumed from its
checkpoint, and an interrupted sweep carried on."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import FAST_RUNS

from agents.experiments import sweep, sweep_plan
from agents.experiments.sweep_plan import Range
from agents.learners.trainer import TrainConfig, Trainer

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(n_robots=2, **FAST_RUNS)  # ~0.05 s an update
TINY_SET = [f"{k}={v}" for k, v in TINY.items()]


def test_a_grid_makes_every_combination_once_per_seed_each_config_checked():
    trials = sweep_plan.plan({"n_robots": 2}, {"lr": [1e-3, 3e-3], "arch": ["shared", "independent"]}, {}, 1,
                             (0, 5))
    assert len(trials) == 2 * 2 * 2 and len({t.name for t in trials}) == 8
    assert {(t.config.lr, t.config.arch, t.config.seed) for t in trials} == {
        (lr, arch, seed) for lr in (1e-3, 3e-3) for arch in ("shared", "independent") for seed in (0, 5)}
    assert all(t.config.n_robots == 2 and t.config.torch_threads == 1 for t in trials)
    assert trials[0].name == "t000-lr=0.001-arch=shared-seed=0" and trials[0].params == {
        "lr": 1e-3, "arch": "shared", "seed": 0}


def test_random_draws_are_the_sweeps_own_reproducible_and_within_their_ranges():
    ranges = {"lr": Range(1e-4, 1e-2, log=True), "entropy_coef": Range(0.0, 0.05)}
    first = sweep_plan.plan({}, {}, ranges, 6, (0,), sample_seed=3)
    again = sweep_plan.plan({}, {}, ranges, 6, (0,), sample_seed=3)
    other = sweep_plan.plan({}, {}, ranges, 6, (0,), sample_seed=4)
    assert [t.params for t in first] == [t.params for t in again] != [t.params for t in other]
    assert all(1e-4 <= t.config.lr <= 1e-2 and 0 <= t.config.entropy_coef <= 0.05 for t in first)
    assert len({round(t.config.lr, 12) for t in first}) == 6


@pytest.mark.parametrize("argv, message", [
    (["--grid", "speed=1,2"], "argument --grid: unknown TrainConfig field 'speed'"),
    (["--grid", "lr="], "argument --grid: lr needs at least one value.*an empty grid has no trials"),
    (["--grid", "lr=0.001,"], "argument --grid: lr needs at least one value"),
    (["--grid", "lr=fast"], "argument --grid: lr must be a float, got 'fast'"),
    (["--grid", "lr=5"], r"trial t000-lr=5-seed=0: lr must be above 0 and at most 1, got 5.0"),
    (["--grid", "seed=1,2"], "argument --grid: seed is set by --seeds, not --grid"),
    (["--grid", "lr=0.1", "lr=0.2"], "argument --grid: lr is given twice"),
    (["--uniform", "lr=0.01:0.001"], "argument --uniform: lr needs LOW:HIGH with LOW below HIGH"),
    (["--uniform", "lr=0.01"], "argument --uniform: lr needs LOW:HIGH, two numbers"),
    (["--uniform", "arch=1:2"], "argument --uniform: arch is not a number setting"),
    (["--log-uniform", "lr=0:0.01"], "argument --log-uniform: lr: a log-uniform range must be above 0"),
    (["--set", "lr=0.001", "--grid", "lr=0.002,0.003"], "lr is both fixed and varied"),
    (["--set", "torch_threads=2"], "argument --set: torch_threads is set by the sweep"),
    (["--grid", "n_robots=" + ",".join(map(str, range(2, 102))), "arch=" + ",".join(["shared"] * 101)],
     "the sweep has 10,100 trials; at most 10,000"),
    (["--seeds", "-1"], "argument --seeds"),
])
def test_a_bad_sweep_is_refused_naming_the_field_before_ray_starts(argv, message, capsys, monkeypatch):
    monkeypatch.setattr(sweep, "connect", lambda *a: pytest.fail("Ray was started for a bad sweep"))
    with pytest.raises(SystemExit) as exit:
        sweep.main(argv + ["--out", "/tmp/never-written"])
    import re

    assert exit.value.code == 2 and re.search(message, capsys.readouterr().err)


@pytest.mark.parametrize("where", ["a file", "/dev/full", "/proc/sweep", "a link to a file"])
def test_an_out_folder_it_cannot_write_is_refused_naming_it_before_ray_starts(where, tmp_path, capsys, monkeypatch):
    # each ended in a traceback (no file harmed)
    monkeypatch.setattr(sweep, "connect", lambda *a: pytest.fail("Ray was started for a bad --out"))
    target = tmp_path / "results.csv"
    target.write_text("kept")
    out = {"a file": target, "a link to a file": tmp_path / "link"}.get(where, Path(where))
    if where == "a link to a file":
        out.symlink_to(target)
    with pytest.raises(SystemExit) as exit:
        sweep.main(["--set", *TINY_SET, "--out", str(out), "--serial"])
    assert exit.value.code == 2 and "argument --out:" in capsys.readouterr().err
    assert target.read_text() == "kept"


def test_a_trainer_resumes_from_its_state_and_ends_at_the_same_update():
    config = TrainConfig(**TINY, total_timesteps=5 * 800, torch_threads=1)
    whole = Trainer(config)
    assert len(list(whole.run())) == 5
    first = Trainer(config)
    for _ in range(2):
        first.train_step()
    state = first.state()
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"trainer-state-{os.getpid()}.pt"
    torch.save(state, path)  # as a checkpoint holds it: read back with weights_only
    resumed = Trainer(config)
    resumed.restore(torch.load(path, weights_only=True))
    path.unlink()
    assert (resumed.updates, resumed.timesteps) == (2, 1600)
    assert all(torch.equal(a, b) for a, b in zip(resumed.model.state_dict().values(),
                                                 first.model.state_dict().values()))
    assert resumed.optimizer.state_dict()["state"][0]["step"] == first.optimizer.state_dict()["state"][0]["step"]
    assert [r["update"] for r in resumed.run()] == [3, 4, 5]  # the same budget: ends where the whole run did
    with pytest.raises(ValueError, match="another run .*lr"):
        Trainer(TrainConfig(**TINY, lr=1e-3, torch_threads=1)).restore(state)


def test_the_serial_path_writes_a_curve_a_row_per_update_and_the_summary(tmp_path, capsys):
    assert sweep.main(["--set", *TINY_SET, "total_timesteps=2400", "--grid", "lr=0.001,0.003", "--serial",
                       "--out", str(tmp_path), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert [row["updates"] for row in result["trials"]] == [3, 3] and result["serial"]
    rows = list(csv.DictReader(open(tmp_path / "runs" / "t000-lr=0.001-seed=0.csv")))
    assert [int(r["update"]) for r in rows] == [1, 2, 3] and rows[-1]["timesteps"] == "2400"
    summary = list(csv.DictReader(open(tmp_path / "sweep.csv")))
    assert [s["lr"] for s in summary] == ["0.001", "0.003"] and (tmp_path / "sweep.png").stat().st_size > 0


# ----------------------------------------------------------------- on Ray

def curve(folder: Path, trial: str) -> list[dict]:
    return [{k: r[k] for k in sweep.LEARNING_FIELDS} for r in csv.DictReader(open(folder / "runs" / f"{trial}.csv"))]


@pytest.mark.slow
def test_a_sweep_on_ray_gives_the_serial_paths_curves(local_ray, tmp_path, capsys):
    argv = ["--set", *TINY_SET, "total_timesteps=1600", "--grid", "lr=0.001,0.003", "--checkpoint-every", "1"]
    assert sweep.main(argv + ["--out", str(tmp_path / "ray"), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)  # Tune's own tables went to stderr: stdout is one JSON object
    assert not result["serial"] and [row["updates"] for row in result["trials"]] == [2, 2]
    assert sweep.main(argv + ["--out", str(tmp_path / "serial"), "--serial"]) == 0
    for trial in ("t000-lr=0.001-seed=0", "t001-lr=0.003-seed=0"):
        on_ray = curve(tmp_path / "ray", trial)
        assert len(on_ray) == 2 and on_ray == curve(tmp_path / "serial", trial)
        assert len(list((tmp_path / "ray" / "tune" / "sweep" / trial).glob("checkpoint_*"))) == 2
    assert local_ray.is_initialized()  # a Ray it did not start is left running


@pytest.mark.slow
def test_the_runner_turns_rays_usage_reports_off_and_leaves_a_running_ray_alone(local_ray, monkeypatch):
    monkeypatch.delenv("RAY_USAGE_STATS_ENABLED", raising=False)
    assert sweep.connect() is False and local_ray.is_initialized()
    assert os.environ["RAY_USAGE_STATS_ENABLED"] == "0"


def listening_addresses(pids: set[int]) -> set[str]:
    """The local addresses (hex, as /proc/net/tcp* writes them) that the processes `pids` listen on."""
    inodes = set()
    for pid in pids:
        try:
            links = [os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd")]
        except OSError:  # gone, or not ours
            continue
        inodes.update(link[8:-1] for link in links if link.startswith("socket:["))
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: LISTEN
                found.add(fields[1].rsplit(":", 1)[0])
    return found


LOOPBACK = {"0100007F", "0000000000000000FFFF00000100007F", "00000000000000000000000001000000"}  # 127.0.0.1, ::1


def ray_processes() -> set[int]:
    """Pids of this machine's Ray processes (its GCS, raylets, workers, agents) started by this test process."""
    ours = {os.getpid()}
    found = set()
    for _ in range(4):  # children of children: the raylet starts the workers
        for entry in Path("/proc").iterdir():
            try:
                if entry.name.isdigit() and int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) in ours:
                    found.add(int(entry.name))
            except (OSError, ValueError, IndexError):
                continue
        ours |= found
    return found


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="reads Linux's /proc")
def test_the_local_ray_listens_on_the_loopback_only(local_ray):
    # Ray took this machine's outward address for its node and listened on every interface
    assert local_ray.get(local_ray.remote(lambda: os.getpid()).remote()) > 0  # a worker is up
    addresses = listening_addresses(ray_processes())
    assert addresses and addresses <= LOOPBACK, addresses
    assert {node["NodeManagerAddress"] for node in local_ray.nodes()} == {"127.0.0.1"}


def test_a_ray_address_that_does_not_answer_ends_the_command_in_seconds(monkeypatch):
    # RAY_ADDRESS=127.0.0.1:1 made Ray retry the machine's outward address for over 200 s
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")
    started = time.monotonic()
    with pytest.raises(SystemExit, match="Ray at 127.0.0.1:1 does not answer"):
        sweep.connect()
    assert time.monotonic() - started < sweep.RAY_REACH_S + 5
    for bad in ("no-port", "host:0", "ray://:10001", "a:b"):
        with pytest.raises(SystemExit, match="is not host:port"):
            sweep.connect(bad)


def test_the_cli_says_an_unreachable_ray_address_without_a_traceback(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_ADDRESS": "127.0.0.1:1"}
    done = subprocess.run([sys.executable, "-m", "agents.experiments.sweep", "--set", *TINY_SET, "total_timesteps=800",
                           "--out", str(tmp_path)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and "Ray at 127.0.0.1:1 does not answer" in done.stderr
    assert "Traceback" not in done.stderr


def start_sweep(out: Path, *extra) -> subprocess.Popen:
    """`python -m agents.experiments.sweep` in its own process (its own local Ray), its output to out/log."""
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "agents.experiments.sweep", "--out", str(out), *extra], cwd=ROOT, env=env,
                            stdout=open(out / "log", "w"), stderr=subprocess.STDOUT, start_new_session=True)


def results(trial_folder: Path) -> list[dict]:
    path = trial_folder / "result.json"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def wait_for(condition, seconds: float, what: str):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"gave up waiting for {what} after {seconds} s")


SLOW_UPDATES = dict(n_robots=4, n_envs=32, rollout_steps=100, minibatches=4, epochs=2)  # ~0.3 s an update


def trial_process(session: int) -> int | None:
    """The pid of the Ray worker running a trial (Tune's 'ray::ImplicitFunc') in this process session, if any."""
    for entry in Path("/proc").iterdir():
        try:
            if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[3]) == session and \
                    (entry / "cmdline").read_bytes().startswith(b"ray::ImplicitFunc"):
                return int(entry.name)
        except (OSError, ValueError, IndexError):
            continue
    return None


@pytest.mark.slow
def test_a_killed_trial_resumes_from_its_last_checkpoint_and_runs_every_update_once(tmp_path):
    updates = 40  # ~12 s: the kill after update 8 comes long before the end
    setting = [f"{k}={v}" for k, v in SLOW_UPDATES.items()] + [f"total_timesteps={updates * 3200}"]
    process = start_sweep(tmp_path, "--set", *setting, "--checkpoint-every", "4", "--max-failures", "2")
    trial = tmp_path / "tune" / "sweep" / "t000-seed=0"
    try:
        # killed once its second checkpoint (update 8) is written, before the end
        wait_for(lambda: (trial / "checkpoint_000001").exists(), 240, "the trial's second checkpoint")
        killed = wait_for(lambda: trial_process(process.pid), 10, "the trial's worker process")
        os.kill(killed, signal.SIGKILL)
        assert process.wait(timeout=300) == 0, (tmp_path / "log").read_text()[-3000:]
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    rows = curve(tmp_path, "t000-seed=0")
    assert [int(r["update"]) for r in rows] == list(range(1, updates + 1))  # each once, none lost
    assert rows[-1]["timesteps"] == str(updates * 3200)
    reports = results(trial)
    pids = list(dict.fromkeys(r["pid"] for r in reports))
    assert len(pids) == 2 and pids[0] == killed  # the killed process, then the one that resumed
    resumed_at = next(r["update"] for r in reports if r["pid"] == pids[1])
    # right after a checkpoint Tune had registered (the one at 8 may still have been on its way: then 4), not from
    # the start
    assert resumed_at > 1 and (resumed_at - 1) % 4 == 0, resumed_at


@pytest.mark.slow
def test_an_interrupted_sweep_carries_on_with_resume_without_training_again_what_had_ended(tmp_path):
    setting = ["--set", *TINY_SET, "total_timesteps=8000", "--grid", "lr=0.001,0.002,0.003", "--concurrent", "1",
               "--checkpoint-every", "2"]
    first = start_sweep(tmp_path, *setting)
    done = tmp_path / "tune" / "sweep" / "t000-lr=0.001-seed=0"
    try:
        wait_for(lambda: any(r["update"] == 10 for r in results(done)), 240, "the first trial's end")
        os.killpg(first.pid, signal.SIGINT)  # as Ctrl-C would: Tune saves the experiment's state and stops
        first.wait(timeout=120)
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
    ended_reports = len(results(done))
    again = start_sweep(tmp_path, *setting, "--resume")
    assert again.wait(timeout=300) == 0, (tmp_path / "log").read_text()[-3000:]
    summary = list(csv.DictReader(open(tmp_path / "sweep.csv")))
    assert [int(s["updates"]) for s in summary] == [10, 10, 10]
    assert len(results(done)) == ended_reports  # the trial that had ended was not trained again


@pytest.mark.slow
def test_asha_stops_poor_trials_early_and_lets_the_best_run_its_budget(local_ray, tmp_path, capsys):
    # 6 seeds, 6 updates each, judged after the first: ASHA keeps about the best quarter at each rung
    assert sweep.main(["--set", *TINY_SET, "total_timesteps=4800", "--seeds", *map(str, range(6)), "--asha",
                       "--grace-updates", "1", "--out", str(tmp_path), "--json"]) == 0
    updates = [row["updates"] for row in json.loads(capsys.readouterr().out)["trials"]]
    assert max(updates) == 6 and min(updates) < 6, updates


def test_a_trials_checkpoint_carries_its_curve_so_far_and_a_resumed_try_carries_it_on():
    config = TrainConfig(**TINY, total_timesteps=4 * 800, torch_threads=1)
    reports = []
    assert sweep.train_trial(config, lambda metrics, state: reports.append((metrics, state)), None, 2) == 4
    states = [state for _, state in reports]
    assert [s is not None for s in states] == [False, True, False, True]  # every 2 updates, and the last
    assert [row["update"] for row in states[1][sweep.CURVE_KEY]] == [1, 2]
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"trial-state-{os.getpid()}.pt"
    torch.save(states[1], path)  # as a Tune checkpoint holds it
    saved = torch.load(path, weights_only=True)
    path.unlink()
    again = []
    assert sweep.train_trial(config, lambda metrics, state: again.append(state), saved, 2) == 4
    curve = again[-1][sweep.CURVE_KEY]
    assert [row["update"] for row in curve] == [1, 2, 3, 4]  # the resumed try's last state holds the whole curve
    assert curve[:2] == [metrics for metrics, _ in reports[:2]]


def test_the_curve_takes_the_reports_and_fills_what_was_lost_from_the_checkpoint():
    saved = [{"update": u, "team_reward": 10.0 * u} for u in range(1, 9)]
    reported = [{"update": u, "team_reward": 10.0 * u, "extra": 1} for u in (1, 2, 3, 4, 5, 6)]
    reported += [{"update": 5, "team_reward": 55.0}, {"update": 9, "team_reward": 90.0, "deliveries": float("nan")}]
    rows = sweep.merged_curve(reported, saved)
    assert [r["update"] for r in rows] == list(range(1, 10))  # 7 and 8 from the checkpoint, 9 reported after it
    assert rows[4]["team_reward"] == 55.0 and rows[6] == {"update": 7, "team_reward": 70.0}  # a retry's last word
    assert "extra" not in rows[0] and "deliveries" not in rows[8]  # curve fields only, no NaN
