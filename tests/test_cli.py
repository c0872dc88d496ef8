"""Bad input to every command line: exit code 2, one message naming the flag and what it allows, no traceback.

Most rows call the CLI's main(argv) in this process (a subprocess costs a second or two for torch);
a few run `python -m ...` for real, to check the exit code and stderr a shell user sees.
"""
import re
import subprocess
import sys
from pathlib import Path

import pytest

from agents.experiments import evaluate, train
from benchmarks import learning, quality, speed

ROOT = Path(__file__).resolve().parents[1]
CLIS = {"agents.experiments.evaluate": evaluate.main, "agents.experiments.train": train.main, "benchmarks.speed": speed.main,
        "benchmarks.quality": quality.main, "benchmarks.learning": learning.main}
OUT = ["--out", "/tmp/never-written/m.pt"]  # train needs --out; no row gets as far as writing it

ROWS = [
    ("agents.experiments.evaluate", ["--robots", "0"], r"argument --robots: must be from 1 to 1,000, got 0"),
    ("agents.experiments.evaluate", ["--robots", "10000"], r"argument --robots: must be from 1 to 1,000"),
    ("agents.experiments.evaluate", ["--robots", "2.5"], r"argument --robots: expected an integer from 1 to 1,000, got '2.5'"),
    ("agents.experiments.evaluate", ["--robots", "100"], r"argument --robots: layout 'classic': 100 robots do not fit"),
    ("agents.experiments.evaluate", ["--steps", "-5"], r"argument --steps: must be from 1 to 100,000, got -5"),
    ("agents.experiments.evaluate", ["--episodes", "0"], r"argument --episodes: must be from 1 to 100,000"),
    ("agents.experiments.evaluate", ["--episodes", "100000", "--steps", "100000"],
     r"--episodes x --steps: 100,000 x 100,000 = 10,000,000,000 steps; at most 100,000,000"),
    ("agents.experiments.evaluate", ["--seed", "-1"], r"argument --seed: must be from 0 to 4,294,967,295, got -1"),
    ("agents.experiments.evaluate", ["--seed", "nan"], r"argument --seed: expected an integer"),
    ("agents.experiments.evaluate", ["--seed", str(2**63)], r"argument --seed: must be from 0 to 4,294,967,295, got 9,223"),
    ("agents.experiments.evaluate", ["--policy", "telepathy"], r"argument --policy: invalid choice: 'telepathy'"),
    ("agents.experiments.evaluate", ["--layout", "moon"], r"argument --layout: unknown layout 'moon'"),
    ("agents.experiments.evaluate", ["--layout", "random-200x200"], r"argument --layout: 'random-200x200' has 40,000 cells"),
    ("agents.experiments.evaluate", ["--layout", "random-99999999x99999999"], r"argument --layout: .* at most 16,384"),
    ("agents.experiments.evaluate", ["--policy", "ippo"], r"argument --checkpoint: --policy ippo needs a model file"),
    ("agents.experiments.evaluate", ["--policy", "bfs", "--checkpoint", "m.pt"], r"argument --checkpoint: only --policy ippo"),
    ("agents.experiments.evaluate", ["--policy", "ippo", "--checkpoint", "/nonexistent.pt"],
     r"argument --checkpoint: /nonexistent.pt: no such checkpoint file"),
    ("agents.experiments.evaluate", ["--policy", "ippo", "--checkpoint", "/etc/hostname"],
     r"argument --checkpoint: /etc/hostname: not a readable torch checkpoint"),
    ("agents.experiments.evaluate", ["--bogus"], r"unrecognized arguments: --bogus"),
    ("agents.experiments.train", ["--robots", "0", *OUT], r"argument --robots: must be from 1 to 1,000, got 0"),
    ("agents.experiments.train", ["--robots", "10000", *OUT], r"argument --robots: must be from 1 to 1,000, got 10,000"),
    ("agents.experiments.train", ["--robots", "x", *OUT], r"argument --robots: expected an integer from 1 to 1,000, got 'x'"),
    ("agents.experiments.train", ["--layout", "moon", *OUT], r"unknown layout 'moon'"),
    ("agents.experiments.train", ["--timesteps", "-5", *OUT], r"(--timesteps|total_timesteps)\b.*got -5"),
    ("agents.experiments.train", ["--timesteps", "0", *OUT], r"(--timesteps|total_timesteps)\b.*got 0"),
    ("agents.experiments.train", ["--minutes", "-1", *OUT], r"argument --minutes: must be a number above 0 and at most 10,080, got '-1'"),
    ("agents.experiments.train", ["--minutes", "nan", *OUT], r"argument --minutes: must be a number above 0 and at most 10,080, got 'nan'"),
    ("agents.experiments.train", ["--out", "/proc/none/m.pt", "--timesteps", "100"], r"argument --out: cannot create the folder"),
    ("agents.experiments.train", ["--task", "cleaning", "--arch", "central", "--robots", "5", "--layout", "paper12", *OUT],
     r"argument --arch: arch 'central' picks one joint action out of 5\^N: allowed for at most 4 robots, got 5"),
    ("agents.experiments.train", ["--max-steps", "0", *OUT], r"argument --max-steps: expected a positive integer or 'none'"),
    ("agents.experiments.train", ["--layout", "random-300x300", *OUT], r"random layout: at most 16,384 cells"),
    ("agents.experiments.train", ["--timesteps", "10", "--minutes", "1", *OUT], r"--minutes: not allowed with argument --time"),
    ("agents.experiments.train", ["--arch", "telepathic", *OUT], r"argument --arch: invalid choice: 'telepathic'"),
    ("agents.experiments.train", ["--envs", "0", *OUT], r"argument --envs: must be from 1 to 4,096, got 0"),
    ("agents.experiments.train", ["--envs", "100000", *OUT], r"argument --envs: must be from 1 to 4,096, got 100,000"),
    ("agents.experiments.train", ["--lr", "nan", *OUT], r"argument --lr: must be a number above 0 and at most 1, got 'nan'"),
    ("agents.experiments.train", ["--lr", "0", *OUT], r"argument --lr: must be a number above 0 and at most 1, got '0'"),
    ("agents.experiments.train", ["--entropy-coef", "-1", *OUT], r"argument --entropy-coef: must be a number from 0 to 10, got '-1'"),
    ("agents.experiments.train", ["--target-kl", "0", *OUT], r"argument --target-kl: must be a number above 0 and at most 10, got '0'"),
    ("agents.experiments.train", ["--threads", "0", *OUT], r"argument --threads: must be from 1 to 256, got 0"),
    ("agents.experiments.train", ["--init", "/etc/hostname", "--timesteps", "100", *OUT], r"/etc/hostname: not a readable torch"),
    ("agents.experiments.train", [], r"the following arguments are required: --out"),
    ("agents.experiments.train", ["--seed", "-1", *OUT], r"argument --seed: must be from 0 to 4,294,967,295, got -1"),
    ("agents.experiments.train", ["--seed", str(2**64), *OUT], r"argument --seed: must be from 0 to 4,294,967,295, got 18,446"),
    ("agents.experiments.train", ["--out", "/tmp/never-written/m.csv"], r"argument --out: .*m\.csv must end in \.pt"),
    ("agents.experiments.train", ["--out", "/proc/m.pt", "--timesteps", "100"], r"argument --out: cannot write in the folder /proc"),
    ("benchmarks.speed", ["--bogus"], r"unrecognized arguments: --bogus"),
    ("benchmarks.speed", ["--json", "yes"], r"unrecognized arguments: yes"),
    ("benchmarks.quality", ["--robots", "0"], r"argument --robots: must be from 1 to 1,000, got 0"),
    ("benchmarks.quality", ["--robots", "2", "100"], r"argument --robots: layout 'classic': 100 robots do not fit"),
    ("benchmarks.quality", ["--episodes", "-1"], r"argument --episodes: must be from 1 to 100,000, got -1"),
    ("benchmarks.quality", ["--steps", "x"], r"argument --steps: expected an integer from 1 to 100,000, got 'x'"),
    ("benchmarks.quality", ["--episodes", "100000", "--steps", "1000"], r"x 24 evaluations = 2,400,000,000 steps"),
    ("benchmarks.quality", ["--seed", "-3"], r"argument --seed: must be from 0 to"),
    ("benchmarks.quality", ["--layout", "moon"], r"argument --layout: unknown layout 'moon'"),
    ("benchmarks.quality", ["--layout", "random-500x500"], r"argument --layout: 'random-500x500' has 250,000 cells"),
    ("benchmarks.quality", ["--checkpoints", "/nonexistent"], r"argument --checkpoints: /nonexistent is not a folder"),
    ("benchmarks.learning", ["--seconds", "0"], r"argument --seconds: must be a number above 0 and at most 86,400, got '0'"),
    ("benchmarks.learning", ["--seconds", "nan"], r"argument --seconds: must be a number above 0 and at most 86,400"),
    ("benchmarks.learning", ["--seconds", "1e9"], r"argument --seconds: must be a number above 0 and at most 86,400"),
    ("benchmarks.learning", ["--eval-every", "-1"], r"argument --eval-every: must be a number above 0"),
    ("benchmarks.learning", ["--episodes", "0"], r"argument --episodes: must be from 1 to 10,000, got 0"),
    ("benchmarks.learning", ["--target", "inf"], r"argument --target: must be a number from 0 to 1e\+06"),
    ("benchmarks.learning", ["--set", "lr=abc"], r"argument --set: lr must be a float, got 'abc'"),
    ("benchmarks.learning", ["--set", "lr=5"], r"argument --set: lr must be above 0 and at most 1, got 5.0"),
    ("benchmarks.learning", ["--set", "bogus=1"], r"argument --set: unknown TrainConfig field 'bogus'; --set takes: "
                                                 r"n_robots, .*, init_checkpoint, .*, torch_threads$"),
    ("benchmarks.learning", ["--set", "seed=-1"], r"argument --set: seed must be from 0 to 4,294,967,295, got -1"),
    ("benchmarks.learning", ["--set", f"seed={2**64}"], r"argument --set: seed must be from 0 to 4,294,967,295"),
    ("benchmarks.learning", ["--set", "total_timesteps=5"], r"argument --set: total_timesteps is set by --seconds"),
    ("benchmarks.learning", ["--set", "solver_features=1"], r"argument --set: solver_features is set by --solver-f"),
    ("benchmarks.learning", ["--set", "torch_threads=1.5"], r"argument --set: torch_threads must be an int, got '1.5'"),
    ("benchmarks.learning", ["--set", "lr"], r"argument --set: 'lr' is not KEY=VALUE"),
    ("benchmarks.learning", ["--set", "anneal_lr=maybe"], r"argument --set: anneal_lr must be true or false"),
    ("benchmarks.learning", ["--set", "n_robots=500"], r"argument --set: layout 'classic': 500 robots do not fit"),
    ("benchmarks.learning", ["--set", "layout=random-300x300"], r"argument --set layout: 'random-300x300' has 90,000"),
]


def run_main(cli: str, argv: list[str], capsys) -> tuple[int, str]:
    """(exit code, stderr) of the CLI's main(argv); any other exception fails the test, as a traceback would."""
    try:
        code = CLIS[cli](argv)
    except SystemExit as exit:
        code = exit.code
    return code, capsys.readouterr().err


def _id(row) -> str:
    cli, argv, _ = row
    return f"{cli.split('.')[1]}:{' '.join(a for a in argv if a not in OUT)[:40] or '(none)'}"


@pytest.mark.parametrize("cli, argv, message", ROWS, ids=[_id(row) for row in ROWS])
def test_bad_input_exits_2_with_a_message_naming_the_flag(cli, argv, message, capsys):
    code, err = run_main(cli, argv, capsys)
    assert code == 2, err
    last = err.strip().splitlines()[-1]  # argparse's usage lines, then the one line that says what is wrong
    assert "error: " in last and re.search(message, last), err
    assert "Traceback" not in err


SHELL_ROWS = [  # run as a user would: the exit code and stderr of a real process
    ("agents.experiments.evaluate", ["--robots", "0"], "argument --robots: must be from 1 to 1,000, got 0"),
    ("agents.experiments.evaluate", ["--policy", "ippo", "--checkpoint", "/etc/hostname"], "not a readable torch checkpoint"),
    ("agents.experiments.train", ["--lr", "nan", *OUT], "argument --lr: must be a number above 0 and at most 1, got 'nan'"),
    ("benchmarks.quality", ["--layout", "moon"], "argument --layout: unknown layout 'moon'"),
    ("benchmarks.speed", ["--bogus"], "unrecognized arguments: --bogus"),
    ("benchmarks.learning", ["--set", "lr=abc"], "argument --set: lr must be a float, got 'abc'"),
]


@pytest.mark.parametrize("cli, argv, message", SHELL_ROWS, ids=[f"{c.split('.')[1]}:{a[0]}" for c, a, _ in SHELL_ROWS])
def test_bad_input_in_a_real_process_exits_2_without_a_traceback(cli, argv, message):
    done = subprocess.run([sys.executable, "-m", cli, *argv], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert done.stdout == ""  # nothing half-printed before the refusal


@pytest.mark.parametrize("out", ["/proc/no-such-folder/m.pt", "/proc/m.pt", "a-folder.pt", "a-folder.csv"])
def test_train_refuses_an_out_path_it_cannot_write_before_training(out, tmp_path, capsys):
    if out.startswith("a-folder"):  # a folder where the checkpoint, or its CSV, would go
        (tmp_path / out).mkdir()
        out = tmp_path / "a-folder.pt"
    code, err = run_main("agents.experiments.train", ["--timesteps", "100", "--envs", "1", "--json", "--out", str(out)], capsys)
    assert code == 2 and "--out" in err


def test_good_input_still_works_after_the_checks(capsys):
    """The checks refuse only what is wrong: a small evaluation and quality table run and print JSON."""
    import json

    assert evaluate.main(["--policy", "greedy", "--robots", "3", "--episodes", "2", "--steps", "10", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 2
    assert evaluate.main(["--layout", "random-48x48-s1", "--episodes", "1", "--steps", "5", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["policy"] == "pibt"
    assert learning.parse_overrides(["lr=0.001", "anneal_lr=true", "target_kl=0.05"]) == {
        "lr": 0.001, "anneal_lr": True, "target_kl": 0.05}
