"""agents/experiments/train.py's own functions, called in-process: the flags to a TrainConfig, the progress line,
the stop handler, the --out checks, the error wording and the CSV beside the checkpoint. (Bad flags through
main: test_cli.py; signals mid-run: test_cli_hardening.py.)"""
import argparse
import csv
import signal
import threading

import pytest

from agents.experiments import train
from agents.learners.trainer import TrainConfig, Trainer
from warehouse.settings import SettingError


def config(*argv):
    return train.config_from_args(train.build_parser().parse_args([*argv, "--out", "m.pt"]))


# ----------------------------------------------------------------- flags -> TrainConfig

@pytest.mark.parametrize("text, value", [("none", train.NO_LIMIT), (" None ", train.NO_LIMIT), ("1", 1), ("250", 250)])
def test_max_steps_takes_a_positive_integer_or_none(text, value):
    assert train._max_steps(text) == value


@pytest.mark.parametrize("text", ["0", "-3", "2.5", "", "many"])
def test_max_steps_refuses_anything_else_quoting_it(text):
    with pytest.raises(argparse.ArgumentTypeError, match=f"got {text!r}"):
        train._max_steps(text)


def test_the_episode_length_defaults_to_the_tasks_own():
    assert config().max_steps == TrainConfig.max_steps == 100  # delivery: a time limit
    assert config("--task", "cleaning", "--layout", "paper12").max_steps is None  # cleaning ends by itself
    with pytest.raises(SettingError, match="max_steps must be set for the delivery task"):
        config("--max-steps", "none")  # a delivery episode has no other end
    assert config("--task", "cleaning", "--layout", "paper12", "--max-steps", "none").max_steps is None
    assert config("--task", "cleaning", "--layout", "paper12", "--max-steps", "40").max_steps == 40


def test_the_budget_is_timesteps_or_minutes_never_both():
    assert (config().total_timesteps, config().time_budget_s) == (TrainConfig.total_timesteps, None)
    assert (config("--timesteps", "1234").total_timesteps, config("--timesteps", "1234").time_budget_s) == (1234, None)
    timed = config("--minutes", "2.5")
    assert (timed.total_timesteps, timed.time_budget_s) == (None, 150.0)  # the default step cap is dropped


def test_a_preset_sets_its_fields_and_a_given_flag_wins_over_it():
    paper = config("--preset", "paper")
    assert (paper.lr, paper.gamma, paper.target_kl, paper.entropy_coef) == (1.5e-4, 0.995, 0.0325, 1e-4)
    mine = config("--preset", "paper", "--lr", "0.01")
    assert mine.lr == 0.01 and mine.gamma == 0.995
    view = config("--preset", "view")
    assert (view.arch, view.view, view.hidden) == ("shared", 7, 64)
    assert config("--preset", "view", "--hidden", "32").hidden == 32


def test_flags_reach_their_fields():
    cfg = config("--robots", "3", "--layout", "wide", "--envs", "5", "--seed", "9", "--arch", "shared",
                 "--solver-features")
    assert (cfg.n_robots, cfg.layout, cfg.n_envs, cfg.seed, cfg.arch, cfg.solver_features) == (3, "wide", 5, 9,
                                                                                                 "shared", True)


def test_the_parser_has_a_flag_for_every_declared_setting_that_has_one():
    parser = train.build_parser()
    options = {o for action in parser._actions for o in action.option_strings}
    assert set(train.FIELD_FLAGS.values()) <= options
    assert {"--preset", "--out", "--json", "--max-steps", "--timesteps", "--minutes"} <= options


# ----------------------------------------------------------------- error wording

def test_an_error_names_the_flag_the_user_typed_not_the_field():
    args = train.build_parser().parse_args(["--out", "m.pt"])
    assert train.flag_message(SettingError("n_envs", "n_envs must be from 1 to 4,096"), args) == \
        "argument --envs: n_envs must be from 1 to 4,096"
    # a plain ValueError whose first word is a field
    assert train.flag_message(ValueError("lr must be above 0"), args) == "argument --lr: lr must be above 0"
    # a message that names no field is left as it is
    assert train.flag_message(ValueError("something else broke"), args) == "something else broke"


def test_a_checkpoint_error_of_init_names_init(tmp_path):
    from agents.learners.checkpoint import CheckpointError

    args = train.build_parser().parse_args(["--out", "m.pt", "--init", str(tmp_path / "x.pt")])
    assert train.flag_message(CheckpointError("x.pt: no such checkpoint file"), args) == \
        "argument --init: x.pt: no such checkpoint file"
    plain = train.build_parser().parse_args(["--out", "m.pt"])  # without --init it is not blamed
    assert not train.flag_message(CheckpointError("x.pt: no such checkpoint file"), plain).startswith("argument --init")


# ----------------------------------------------------------------- --out

def test_out_must_end_in_pt(tmp_path):
    with pytest.raises(ValueError, match=r"argument --out: .* must end in \.pt .*m\.csv"):
        train.check_out(tmp_path / "m.ckpt")


def test_out_makes_its_folder_and_leaves_nothing_in_it(tmp_path):
    out = tmp_path / "a" / "b" / "m.pt"
    train.check_out(out)
    assert out.parent.is_dir() and list(out.parent.iterdir()) == []  # the write test's file is gone again


def test_out_or_its_csv_being_a_folder_is_refused(tmp_path):
    (tmp_path / "m.pt").mkdir()
    with pytest.raises(ValueError, match="is a folder"):
        train.check_out(tmp_path / "m.pt")
    (tmp_path / "n.csv").mkdir()
    with pytest.raises(ValueError, match=r"n\.csv is a folder"):
        train.check_out(tmp_path / "n.pt")


# ----------------------------------------------------------------- the progress line

RECORD = dict(timesteps=500, wall_time=3.0, agent_steps_per_s=1234.0, episodes=0, team_reward=1.0, deliveries=2.0,
              collisions=0.5, cleaned=3.0, episode_length=40.0)


def test_the_progress_bar_fills_with_the_share_of_the_budget():
    line = train.progress_line(RECORD, TrainConfig(total_timesteps=1000))
    assert line.startswith("\r[" + "#" * 12 + "." * 12 + "]") and " 50% " in line and "500 steps" in line
    assert "1,234 agent-steps/s" in line and "reward" not in line  # no episode ended yet: nothing to say of one
    timed = train.progress_line({**RECORD, "wall_time": 30.0}, TrainConfig(total_timesteps=None, time_budget_s=40.0))
    assert "#" * 18 + "." * 6 in timed and " 75% " in timed
    over = train.progress_line({**RECORD, "timesteps": 5000}, TrainConfig(total_timesteps=1000))
    assert "#" * 24 + "]" in over and "100%" in over  # never past full


def test_the_progress_line_says_the_tasks_own_score():
    delivery = train.progress_line({**RECORD, "episodes": 4}, TrainConfig(total_timesteps=1000))
    assert "deliveries 2.00" in delivery and "collisions 0.50" in delivery and "length" not in delivery
    cleaning = train.progress_line({**RECORD, "episodes": 4},
                                   TrainConfig(total_timesteps=1000, task="cleaning", layout="paper12"))
    assert "cleaned 3.00 length 40" in cleaning and "deliveries" not in cleaning


# ----------------------------------------------------------------- the stop handler

def test_the_stopper_notes_a_signal_outside_a_call_and_cuts_one_short_inside():
    stopper = train._Stopper()
    stopper(signal.SIGTERM, None)  # not armed: only noted
    assert stopper.signum == signal.SIGTERM and not stopper.cut_short

    stopper = train._Stopper()

    def interrupted():
        stopper(signal.SIGINT, None)
        return "never"

    assert stopper.interruptible(interrupted) is None
    assert stopper.cut_short and stopper.signum == signal.SIGINT
    stopper(signal.SIGTERM, None)  # disarmed after the call; the first signal is the one kept
    assert stopper.signum == signal.SIGINT
    assert stopper.interruptible(lambda x: x + 1, 1) == 2


def test_stop_signals_are_handled_in_the_block_and_restored_after():
    before = {sig: signal.getsignal(sig) for sig in train.STOP_SIGNALS}
    handler = train._Stopper()
    with train._handling_stop_signals(handler):
        assert all(signal.getsignal(sig) is handler for sig in train.STOP_SIGNALS)
    assert {sig: signal.getsignal(sig) for sig in train.STOP_SIGNALS} == before


def test_outside_the_main_thread_the_handlers_are_left_alone():
    before, seen = {sig: signal.getsignal(sig) for sig in train.STOP_SIGNALS}, []

    def body():
        with train._handling_stop_signals(train._Stopper()):
            seen.append({sig: signal.getsignal(sig) for sig in train.STOP_SIGNALS})

    thread = threading.Thread(target=body)
    thread.start()
    thread.join()
    assert seen == [before]


# ----------------------------------------------------------------- train(): the checkpoint and its CSV

def test_train_writes_the_checkpoint_and_one_csv_row_per_update(tmp_path):
    out = tmp_path / "m.pt"
    trainer = Trainer(TrainConfig(n_robots=2, n_envs=2, rollout_steps=20, minibatches=1, epochs=1,
                                  total_timesteps=120))
    record, meta = train.train(trainer, out, train._Stopper(), show_progress=False)
    rows = list(csv.DictReader(out.with_suffix(".csv").open()))
    assert len(rows) == record["update"] == 3  # 120 steps / (2 envs x 20 steps)
    assert tuple(rows[0]) == train.CSV_FIELDS
    assert [int(r["timesteps"]) for r in rows] == [40, 80, 120]
    assert meta["training_steps"] == 120 and out.is_file()
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []  # the growing CSV was moved


def test_a_stop_before_the_first_update_writes_nothing(tmp_path):
    out = tmp_path / "m.pt"
    stopper = train._Stopper()
    stopper(signal.SIGTERM, None)  # a signal already noted: the loop never starts an update
    trainer = Trainer(TrainConfig(n_robots=2, n_envs=2, rollout_steps=20, minibatches=1, epochs=1,
                                  total_timesteps=120))
    with pytest.raises(train.Stopped, match="SIGTERM before the first update") as info:
        train.train(trainer, out, stopper, show_progress=False)
    assert info.value.signum == signal.SIGTERM
    assert list(tmp_path.iterdir()) == []
