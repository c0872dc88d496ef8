"""The command lines under attack (issue 15): each attack is refused or survived, then a good request still works.

Signals are sent in this process from inside the trainer (a patched step), so the moment is exact; one row
sends SIGTERM to a real `python -m agents.experiments.train` as a shell user would.
"""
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

from agents.experiments import evaluate, train
from agents.learners import resources
from agents.learners.checkpoint import MAX_CHECKPOINT_BYTES, load_checkpoint
from agents.learners.trainer import TrainConfig, Trainer
from benchmarks import learning, paper

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--robots", "2", "--envs", "2", "--timesteps", "200", "--json"]  # one update of 2 envs x 100 steps


def run_main(main, argv, capsys) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of a CLI's main(argv)."""
    try:
        code = main(argv)
    except SystemExit as exit:
        code = exit.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(autouse=True)
def stray_signals():
    """A signal that reaches no handler of the run (one landing after main put the old handlers back) is noted and
    fails its test, instead of ending the whole pytest session as a KeyboardInterrupt (seen once in CI)."""
    strays = []
    old = {sig: signal.signal(sig, lambda signum, frame: strays.append(signal.Signals(signum).name))
           for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield strays
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    assert not strays, f"a signal reached no handler of the run: {strays}"


@pytest.fixture
def trained(tmp_path, capsys):
    """A trained keep.pt (and keep.csv) in tmp_path; returns the path and both files' bytes."""
    keep = tmp_path / "keep.pt"
    assert train.main([*TINY, "--out", str(keep)]) == 0
    capsys.readouterr()
    return keep, keep.read_bytes(), keep.with_suffix(".csv").read_bytes()


def signal_on_call(monkeypatch, method: str, sig: int, call: int = 1) -> list:
    """Patch Trainer.<method> to send `sig` to this process on its `call`-th call, after running; returns a
    list that receives the model's weights as they were before that call."""
    original, calls, before = getattr(Trainer, method), [], []

    def patched(self, *args):
        calls.append(1)
        if len(calls) == call:
            before.append({k: v.clone() for k, v in self.model.state_dict().items()})
        result = original(self, *args)
        if len(calls) == call:
            os.kill(os.getpid(), sig)
        return result

    monkeypatch.setattr(Trainer, method, patched)
    return before


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


# 1. a signal during the first update wrote an untrained model (and an empty CSV) over a trained one, rc 0
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_in_the_first_update_writes_nothing(sig, trained, monkeypatch, capsys):
    keep, model_bytes, csv_bytes = trained
    signal_on_call(monkeypatch, "collect_rollout", sig)
    code, out, err = run_main(train.main, ["--robots", "2", "--envs", "2", "--json", "--out", str(keep)], capsys)
    assert code == 128 + sig and out == ""
    assert f"stopped by {signal.Signals(sig).name} before the first update finished: nothing written" in err
    assert keep.read_bytes() == model_bytes and keep.with_suffix(".csv").read_bytes() == csv_bytes
    assert leftovers(keep.parent) == [] and "Traceback" not in err
    assert signal.getsignal(signal.SIGTERM) is not train._Stopper  # the run's handlers are gone again


# 1. SIGTERM mid-training kept the old .pt but wrote the killed run's rows into its CSV
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_mid_update_keeps_the_last_complete_update_in_both_files(sig, trained, monkeypatch, capsys):
    keep, _, _ = trained
    before = signal_on_call(monkeypatch, "update", sig, call=2)  # the second update changes weights, then the signal
    code, out, err = run_main(train.main, ["--robots", "2", "--envs", "2", "--timesteps", "100000", "--json",
                                           "--out", str(keep)], capsys)
    assert code == 0 and f"stopped by {signal.Signals(sig).name}: saving the model of update 1 (200 steps)" in err
    summary = json.loads(out)
    assert summary["timesteps"] == 200 and summary["stopped_by"] == signal.Signals(sig).name
    model, meta = load_checkpoint(keep)
    assert meta["training_steps"] == 200
    for name, tensor in model.state_dict().items():  # the half-done second update is not in the file
        assert torch.equal(tensor, before[0][name]), name
    rows = list(csv.DictReader(open(keep.with_suffix(".csv"))))
    assert [int(r["timesteps"]) for r in rows] == [200]
    assert leftovers(keep.parent) == []


def test_sigterm_to_a_real_process_saves_a_checkpoint_and_csv_that_agree(tmp_path):
    out = tmp_path / "run.pt"
    proc = subprocess.Popen([sys.executable, "-m", "agents.experiments.train", "--robots", "2", "--envs", "4", "--timesteps",
                             "100000000", "--json", "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(  # the temp CSV holds a header and at least one row
            len(p.read_text().splitlines()) >= 2 for p in tmp_path.glob(".run.csv.*.tmp")):
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0 and "stopped by SIGTERM: saving the model of update" in stderr, stderr
    rows = list(csv.DictReader(open(out.with_suffix(".csv"))))
    assert rows and load_checkpoint(out)[1]["training_steps"] == int(rows[-1]["timesteps"])
    assert json.loads(stdout)["timesteps"] == int(rows[-1]["timesteps"]) and leftovers(tmp_path) == []


def test_a_run_that_diverges_writes_nothing(trained, monkeypatch, capsys):
    from agents.learners.trainer import TrainingDiverged

    keep, model_bytes, csv_bytes = trained

    def diverge(self):
        raise TrainingDiverged("non-finite loss (nan) at update 1; try a smaller learning rate")

    monkeypatch.setattr(Trainer, "update", diverge)
    code, _, err = run_main(train.main, [*TINY, "--out", str(keep)], capsys)
    assert code == 1 and "nothing written" in err
    assert keep.read_bytes() == model_bytes and keep.with_suffix(".csv").read_bytes() == csv_bytes


# 2. --out x.csv wrote the checkpoint over its own metrics CSV
def test_out_must_be_a_pt_file_distinct_from_its_csv(tmp_path, capsys):
    target = tmp_path / "x.csv"
    target.write_text("update,timesteps\n1,400\n")
    for out in (target, tmp_path / "model", tmp_path / "model.PT"):
        code, _, err = run_main(train.main, [*TINY, "--out", str(out)], capsys)
        assert code == 2 and f"argument --out: {out} must end in .pt" in err
    assert target.read_text() == "update,timesteps\n1,400\n"
    assert run_main(train.main, [*TINY, "--out", str(tmp_path / "x.pt")], capsys)[0] == 0
    assert load_checkpoint(tmp_path / "x.pt")[1]["training_steps"] == 200


# 3. 460 independent robots trained the whole budget, then could not be saved
def test_a_model_too_big_to_save_is_refused_before_training(capsys):
    with pytest.raises(ValueError, match=r"arguments --robots/--arch/--hidden: 460 robots .* 65\.6 MiB checkpoint; "
                                         r"at most 64 MiB"):
        resources.check_resources(TrainConfig(n_robots=460, layout="random-48x48"), train.FIELD_FLAGS)  # the attack's config, not built
    resources.check_resources(TrainConfig(n_robots=440, layout="random-48x48"), train.FIELD_FLAGS)  # 62.8 MiB: fits
    code, _, err = run_main(train.main, ["--robots", "4", "--hidden", "2048", "--out", "/tmp/never-written/m.pt"],
                            capsys)
    assert code == 2 and "arguments --robots/--arch/--hidden: 4 robots with arch independent, 2048 wide" in err
    assert not Path("/tmp/never-written/m.pt").exists()


@pytest.mark.parametrize("arch, robots", [("independent", 3), ("shared", None), ("team-obs", 5), ("central", 2)])
def test_the_size_estimate_bounds_the_saved_file(arch, robots, tmp_path):
    config = TrainConfig(arch=arch, n_robots=robots or 4, hidden=16, n_envs=1)
    trainer = Trainer(config)
    trainer.save(tmp_path / "m.pt")
    size = (tmp_path / "m.pt").stat().st_size
    weights = resources._weight_bytes(config)
    assert weights == 4 * sum(p.numel() for p in trainer.model.parameters())
    assert weights < size <= weights + resources.CHECKPOINT_OVERHEAD_BYTES
    assert resources.CHECKPOINT_OVERHEAD_BYTES < MAX_CHECKPOINT_BYTES // 100


# 9. 4096 envs x 1000 robots asked for 30.5 GiB at the first allocation
def test_a_run_too_big_for_memory_is_refused_before_anything_is_built(capsys):
    with pytest.raises(ValueError, match=r"arguments --envs/--robots: 4,096 envs of 1,000 robots, 100 steps a rollout,"
                                         r" need about 2\d\d\.\d GiB to train; at most 4 GiB"):
        resources.check_resources(TrainConfig(n_envs=4096, n_robots=1000, layout="random-48x48"), train.FIELD_FLAGS)
    code, _, err = run_main(train.main, ["--envs", "4096", "--robots", "80", "--out", "/tmp/never-written/m.pt"],
                            capsys)
    assert code == 2 and "arguments --envs/--robots: 4,096 envs of 80 robots" in err and "at most 4 GiB" in err
    many = TrainConfig(arch="shared", robot_counts=(2, 1000), n_envs=4096, layout="random-48x48")
    with pytest.raises(ValueError, match=r"arguments --envs/--robot-counts: 4,096 envs of 2/1000 robots"):
        resources.check_resources(many, train.FIELD_FLAGS)
    shipped = "--preset view --layouts classic wide random-12x12-s11 random-16x16-s21 random-16x16-s22 " \
              "random-20x20-s31 --robot-counts 2 4 8 16 32 --envs 120 --out x.pt"  # how view.pt was trained
    assert resources.training_memory(train.config_from_args(train.build_parser().parse_args(shipped.split()))) < 2**30


def test_the_memory_estimate_covers_what_the_trainer_allocates():
    config = TrainConfig(n_robots=3, n_envs=4, rollout_steps=10, minibatches=2)
    trainer = Trainer(config)
    buffers = sum(t.numel() * t.element_size() for r in trainer.rollouts for t in vars(r).values()
                  if isinstance(t, torch.Tensor) and t is not r.current_obs)
    pooled = sum(t.numel() * t.element_size() for t in trainer.training_samples()[0])
    samples = resources.training_memory(config) - 5 * resources._weight_bytes(config)  # less the weights' copies
    assert buffers + pooled <= samples <= 20 * (buffers + pooled)


# 5. --init with a network of another width: a clear message (it was a RuntimeError from load_state_dict once)
def test_init_from_a_network_of_another_width_is_refused(tmp_path, capsys):
    narrow = tmp_path / "narrow.pt"
    assert train.main([*TINY, "--hidden", "8", "--out", str(narrow)]) == 0
    capsys.readouterr()
    code, _, err = run_main(train.main, [*TINY, "--hidden", "16", "--init", str(narrow), "--out",
                                         str(tmp_path / "wide.pt")], capsys)
    assert code == 2 and "argument --init: init_checkpoint" in err and "8-wide network" in err
    assert "16-wide ones (hidden)" in err and "Traceback" not in err and not (tmp_path / "wide.pt").exists()
    assert run_main(train.main, [*TINY, "--hidden", "8", "--init", str(narrow), "--out",
                                 str(tmp_path / "tuned.pt")], capsys)[0] == 0


# 6. --seed at 2^64 and beyond: "Overflow when unpacking long long"; the largest accepted seed trains
def test_the_largest_seed_still_trains_and_evaluates(tmp_path, capsys):
    top = str(2**32 - 1)
    assert run_main(train.main, [*TINY, "--seed", top, "--out", str(tmp_path / "m.pt")], capsys)[0] == 0
    code, out, _ = run_main(evaluate.main, ["--seed", top, "--episodes", "2", "--steps", "5", "--json"], capsys)
    assert code == 0 and json.loads(out)["episodes"] == 2


# 9. agents.experiments.evaluate: episodes x steps x robots was unbounded
def test_evaluate_bounds_the_total_robot_steps(capsys):
    code, _, err = run_main(evaluate.main, ["--robots", "60", "--episodes", "100000", "--steps", "1000"], capsys)
    assert code == 2 and "arguments --episodes x --steps x --robots: 100,000 x 1,000 x 60 = " \
                         "6,000,000,000 robot-steps; at most 1,000,000,000 in one run" in err  # 1e8 steps: allowed before
    code, out, _ = run_main(evaluate.main, ["--robots", "60", "--episodes", "2", "--steps", "5", "--json"], capsys)
    assert code == 0 and json.loads(out)["episodes"] == 2


# 7. benchmarks.learning --set init_checkpoint=... could never be set
def test_learning_takes_init_checkpoint_as_a_path(trained, capsys):
    keep = trained[0]
    assert learning.parse_overrides([f"init_checkpoint={keep}", "torch_threads=1", "max_steps=none"]) == {
        "init_checkpoint": str(keep), "torch_threads": 1, "max_steps": None}
    code, _, err = run_main(learning.main, ["--set", "init_checkpoint=/nonexistent.pt", "n_robots=2", "--seconds",
                                            "1"], capsys)
    assert code == 2 and "argument --set init_checkpoint: /nonexistent.pt: no such checkpoint file" in err
    repeated = learning.build_parser().parse_args(["--set", f"init_checkpoint={keep}", "--set", "n_robots=2"])
    assert repeated.set == [f"init_checkpoint={keep}", "n_robots=2"]  # a second --set dropped the first
    code, _, err = run_main(learning.main, ["--set", "time_budget_s=5"], capsys)
    assert code == 2 and "argument --set: time_budget_s is set by --seconds" in err
    code, out, err = run_main(learning.main, ["--set", f"init_checkpoint={keep}", "n_robots=2", "n_envs=2",
                                              "--seconds", "0.5", "--eval-every", "0.5", "--episodes", "2",
                                              "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["rows"]


def test_learning_refuses_a_run_too_big_for_memory(capsys):
    code, _, err = run_main(learning.main, ["--set", "n_envs=4096", "n_robots=80"], capsys)
    assert code == 2 and "argument --set: arguments --envs/--robots" not in err
    assert "argument --set: n_envs/n_robots: 4,096 envs of 80 robots" in err and "at most 4 GiB" in err


# 8. benchmarks.paper --out <a regular file>: a traceback after training
def test_paper_refuses_an_out_that_is_a_file(tmp_path, capsys):
    a_file = tmp_path / "results.txt"
    a_file.write_text("not a folder")
    for out in (a_file, a_file / "below"):
        code, _, err = run_main(paper.main, ["architectures", "--out", str(out)], capsys)
        assert code == 2 and "argument --out: " in err and str(out) in err and "Traceback" not in err
    (tmp_path / "runs-file").mkdir()
    (tmp_path / "runs-file" / "runs").write_text("")
    code, _, err = run_main(paper.main, ["architectures", "--out", str(tmp_path / "runs-file")], capsys)
    assert code == 2 and "runs" in err and "not a folder" in err
    code, _, err = run_main(paper.main, ["architectures", "--seeds", str(2**64)], capsys)
    assert code == 2 and "argument --seeds: must be from 0 to 4,294,967,295" in err
