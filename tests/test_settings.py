"""Settings declared once (issue 14 A): a declared field is checked, becomes a flag with its help and range,
and appears in the docs' table, with nothing else edited."""
import argparse
import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from agents.learners.trainer import TrainConfig
from warehouse import settings
from warehouse.settings import (
    SettingError,
    add_flags,
    check_settings,
    field_help,
    flags,
    given,
    markdown_table,
    setting,
)

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Extended(TrainConfig):
    """TrainConfig with one more setting, declared the one way a setting is declared."""

    warp: float = setting(1.5, "how fast the warehouse warps", flag="--warp", low=0.0, high=9.0)
    crew: int = setting(3, "robots on the night shift", flag="--crew", low=1, high=12)


def parser_of(cls) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="test")
    add_flags(parser, cls)
    return parser


def test_a_declared_setting_becomes_a_flag_with_its_help_and_range(capsys):
    text = parser_of(Extended).format_help()
    assert "--warp WARP" in text and "how fast the warehouse warps (default 1.5)" in text
    args = parser_of(Extended).parse_args(["--warp", "2.5", "--crew", "4"])
    assert given(args, Extended) == {"warp": 2.5, "crew": 4}
    assert Extended(**given(args, Extended)).validate().warp == 2.5
    with pytest.raises(SystemExit):
        parser_of(Extended).parse_args(["--crew", "13"])
    assert "argument --crew: must be from 1 to 12, got 13" in capsys.readouterr().err


def test_a_declared_setting_is_checked_and_its_error_names_it():
    with pytest.raises(SettingError, match=r"warp must be from 0 to 9, got -1") as refused:
        check_settings(Extended(warp=-1.0))
    assert refused.value.field == "warp"
    with pytest.raises(SettingError, match="crew must be an integer from 1 to 12, got True"):
        check_settings(Extended(crew=True))


def test_a_declared_setting_appears_in_the_docs_table_and_the_help_lines():
    assert "| `warp` | `--warp` | `1.5` | from 0 to 9 | how fast the warehouse warps |" in markdown_table(Extended)
    assert field_help(Extended)["crew"] == "robots on the night shift" and flags(Extended)["crew"] == "--crew"


def test_every_training_setting_can_be_set_from_the_command_line():
    from agents.experiments.train import build_parser

    text = build_parser().format_help()
    missing = [f"{name} ({flag})" for name, flag in flags(TrainConfig).items() if flag not in text]
    assert not missing and set(flags(TrainConfig)) == set(field_help(TrainConfig))


def test_the_learning_page_and_the_app_show_the_declared_table():
    from appkit.tabs.docs import how_it_works_markdown

    table = markdown_table(TrainConfig)
    assert table in (ROOT / "docs" / "learning.md").read_text(), \
        "run `python -m agents.learners.trainer` and paste it in docs/learning.md"
    assert table in how_it_works_markdown()


def test_the_app_explains_ppo_with_the_trainers_own_defaults():
    from appkit.tabs.docs import how_it_works_markdown

    text, defaults = how_it_works_markdown(), TrainConfig()
    assert f"$\\gamma = {defaults.gamma:g}$" in text and f"\\epsilon = {defaults.clip:g}$$" in text
    assert f"c_v = {defaults.value_coef:g}$" in text and "<<" not in text


def test_a_cli_error_names_the_flag_by_the_errors_field_not_its_first_word(tmp_path, capsys):
    from agents.experiments.train import main

    assert main(["--robots", "81", "--out", str(tmp_path / "m.pt")]) == 2  # "layout 'classic': 81 robots..."
    assert capsys.readouterr().err.startswith("error: argument --robots: layout 'classic': 81 robots do not fit")


def test_the_seed_range_is_said_once():
    from agents.experiments import evaluate
    from agents.learners import trainer
    assert evaluate.SEED_RANGE is settings.SEED_RANGE and flags(trainer.TrainConfig)["seed"] == "--seed"
    assert TrainConfig.__dataclass_fields__["seed"].metadata["high"] == settings.SEED_RANGE[1]


def test_no_code_outside_the_task_rules_asks_which_task_it_is():
    # what differs between tasks is said by the Task (ends_itself, score, done_event), not by its name
    import re
    asks = re.compile(r"""(task|\.name)\s*[!=]=\s*["'](delivery|cleaning)["']""")
    found = [f"{path.relative_to(ROOT)}:{n}" for folder in ("warehouse", "agents", "appkit")
             for path in (ROOT / folder).glob("*.py") if path.name != "tasks.py"
             for n, line in enumerate(path.read_text().splitlines(), 1) if asks.search(line)]
    assert not found, found


def test_a_world_setting_the_trainer_takes_is_said_once_in_the_world():
    from warehouse.engine import WorldConfig
    world, train = field_help(WorldConfig), field_help(TrainConfig)
    for name in ("n_robots", "layout", "task", "max_steps", "map_pool", "solver_features", "view", "view_channels",
                 "image"):
        assert train[name] == world[name], name
        assert TrainConfig.__dataclass_fields__[name].default == WorldConfig.__dataclass_fields__[name].default


# ----- a run is a world, a learner and a budget (issue 14 A) -----

def _sections(text: str, titles: list[str]) -> dict[str, str]:
    """title -> the text from that title to the next one (or the end)."""
    starts = [text.index(title) for title in titles]
    return {title: text[start:end] for title, start, end in zip(titles, starts, starts[1:] + [len(text)])}


def test_every_training_setting_says_its_group_and_the_help_and_the_table_show_them_by_group():
    from agents.experiments.train import build_parser

    groups = {f.name: f.metadata["group"] for f in settings.declared(TrainConfig)}
    assert set(groups.values()) == set(TrainConfig.GROUPS), groups  # each in a described group, none left out
    assert groups["n_robots"] == "world" and groups["lr"] == "learner" and groups["total_timesteps"] == "budget"
    help_text, table = build_parser().format_help(), markdown_table(TrainConfig)
    in_help = _sections(help_text, [f"\n{group} settings:\n" for group in TrainConfig.GROUPS])
    in_table = _sections(table, [f"**{group} settings**: {about}\n" for group, about in TrainConfig.GROUPS.items()])
    for group, about in TrainConfig.GROUPS.items():
        assert about in " ".join(in_help[f"\n{group} settings:\n"].split())  # said under the title, wrapped
    for name, group in groups.items():
        assert flags(TrainConfig)[name] in in_help[f"\n{group} settings:\n"], name  # the hand-made flags too
        assert f"| `{name}` |" in in_table[f"**{group} settings**: {TrainConfig.GROUPS[group]}\n"], name


def test_a_world_setting_reaches_the_engine_through_world_config_with_nothing_else_edited(monkeypatch):
    from agents.learners import trainer
    from warehouse.engine import WorldConfig

    @dataclass
    class WindyWorld(WorldConfig):
        wind: float = setting(0.0, "how hard the wind blows through the aisles")

    @dataclass
    class WindyTraining(TrainConfig):
        wind: float = settings.like(WindyWorld, "wind", flag="--wind", low=0.0, high=9.0, group="world")

    monkeypatch.setattr(trainer, "WorldConfig", WindyWorld)
    engine = trainer.Trainer(WindyTraining(wind=3.5, n_envs=2, rollout_steps=2, minibatches=1)).engine
    assert isinstance(engine.config, WindyWorld) and engine.config.wind == 3.5
    assert "--wind WIND" in parser_of(WindyTraining).format_help().split("world settings:")[1]


def test_every_world_setting_of_the_trainer_reaches_its_engines():
    from agents.learners.trainer import Trainer
    from warehouse.engine import WorldConfig
    from warehouse.tasks import CleaningRewards

    config = TrainConfig(n_robots=3, layout="paper12", task="cleaning", max_steps=50, map_pool=2, solver_features=True,
                         view=5, view_channels=("shelf", "field"), reward_changes=("idle=-1", "growth=2"), arch="shared",
                         robot_counts=(2, 3), n_envs=4, rollout_steps=2, minibatches=1)
    shared = [f.name for f in settings.declared(WorldConfig) if f.name in field_help(TrainConfig)]
    # image and view are two observations: image is changed in a second config
    imaged = dataclasses.replace(config, view=0, view_channels=None, image=True)
    assert len(shared) == 9 and all(getattr(config, name) != getattr(WorldConfig(), name) for name in shared
                                    if name != "image") and imaged.image != WorldConfig().image
    for run in (config, imaged):
        engines = [rollout.engine for rollout in Trainer(run).rollouts]
        assert [engine.n_robots for engine in engines] == [2, 3]
        for engine in engines:
            assert {name: getattr(engine.config, name) for name in shared if name != "n_robots"} == {
                name: getattr(run, name) for name in shared if name != "n_robots"}
            assert engine.task.rewards == engine.config.rewards == CleaningRewards(idle=-1.0, growth=2.0)


def test_the_reward_flag_changes_the_engines_reward_table_and_the_model_file_records_it(tmp_path):
    from agents.experiments.train import build_parser, config_from_args, main
    from agents.learners.checkpoint import load_checkpoint
    from agents.learners.trainer import Trainer
    from warehouse.tasks import Rewards

    config = config_from_args(build_parser().parse_args(["--reward", "delivery=5", "step=-0.02", "--own-deliveries",
                                                         "--out", "m.pt"]))
    engine = Trainer(config).rollouts[0].engine
    assert engine.task.rewards == Rewards(delivery=5.0, step=-0.02, shared_delivery=False)
    assert np.float32(5.0) == engine.task._delivery  # what a delivery pays, as the rules compute it
    out = tmp_path / "m.pt"
    assert main(["--reward", "delivery=5", "--envs", "2", "--rollout-steps", "50", "--minibatches", "1",
                 "--timesteps", "100", "--out", str(out), "--json"]) == 0
    assert load_checkpoint(out)[1]["train_config"]["reward_changes"] == ["delivery=5"]


@pytest.mark.parametrize("argv, message", [
    (["--reward", "bogus=1"], "argument --reward: reward_changes: the delivery task has no reward 'bogus' "
                              r"\(in 'bogus=1'\); its rewards are step, collision, pickup, delivery$"),
    (["--reward", "shared_delivery=0"], "no reward 'shared_delivery'.*; shared_delivery is its own setting$"),
    (["--task", "cleaning", "--layout", "paper12", "--reward", "delivery=1"],
     "argument --reward: .*the cleaning task has no reward 'delivery'.*its rewards are first_tile, growth, idle"),
    (["--reward", "delivery=lots"], "argument --reward: reward_changes must be NAME=VALUE with VALUE a number from "
                                    "-1e[+]06 to 1e[+]06, got 'delivery=lots'"),
    (["--reward", "delivery=nan"], "argument --reward: reward_changes must be NAME=VALUE .*got 'delivery=nan'"),
    (["--reward", "delivery=1e300"], "argument --reward: reward_changes must be NAME=VALUE .*got 'delivery=1e300'"),
    (["--reward", "delivery"], "argument --reward: reward_changes must be NAME=VALUE .*got 'delivery'"),
    (["--reward", "step=1", "step=2"], "argument --reward: reward_changes: step is changed twice, got 'step=2'"),
    (["--task", "cleaning", "--layout", "paper12", "--reward", "growth=-2"],
     r"argument --reward: reward_changes: growth must be positive .*got -2.0"),
])
def test_a_bad_reward_change_is_refused_naming_the_flag(argv, message, tmp_path, capsys):
    from agents.experiments.train import main

    assert main([*argv, "--out", str(tmp_path / "m.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert re.search(message, err, re.M), err
    assert not (tmp_path / "m.pt").exists()


def test_the_evaluate_cli_takes_the_world_settings_as_the_world_declares_them(capsys):
    from agents.experiments import evaluate
    from warehouse.engine import WorldConfig

    text = " ".join(evaluate.build_parser().format_help().split())
    for name in evaluate.WORLD_FLAGS:
        assert f"{flags(WorldConfig)[name]} " in text and " ".join(field_help(WorldConfig)[name].split()) in text
    with pytest.raises(SystemExit):  # the declared range, checked as the flag is parsed
        evaluate.main(["--robots", "1001", "--episodes", "1"])
    assert "argument --robots: must be from 1 to 1,000, got 1,001" in capsys.readouterr().err
    assert flags(WorldConfig)["n_robots"] == flags(TrainConfig)["n_robots"]  # one flag for one setting, everywhere


def test_the_servers_limits_are_declared_once_and_the_app_page_shows_them():
    import re

    from appkit import settings as app_settings

    assert app_settings.limits_table() in (ROOT / "docs" / "app.md").read_text(), \
        "paste `python -m appkit.settings` in docs/app.md"
    read = {name for path in (ROOT / "appkit").glob("*.py") for name in re.findall(
        r"""_env_int\(\s*["'](\w+)["']""", path.read_text())}
    assert read == set(app_settings.LIMITS) and len(read) >= 25  # every limit read goes into the table


@pytest.mark.parametrize("n, parts, shares", [(10, 3, [4, 3, 3]), (9, 3, [3, 3, 3]), (2, 4, [1, 1, 0, 0]),
                                              (0, 2, [0, 0]), (7, 1, [7])])
def test_split_evenly_gives_whole_shares_that_differ_by_at_most_one_the_larger_first(n, parts, shares):
    assert settings.split_evenly(n, parts) == shares
    with pytest.raises(ValueError, match="at least one part"):
        settings.split_evenly(n, 0)


def test_the_trainer_and_its_memory_estimate_split_the_envs_between_worlds_alike():
    from agents.learners import resources

    config = TrainConfig(arch="shared", robot_counts=(2, 3, 5), n_envs=10)
    assert settings.split_evenly(10, 3) == [4, 3, 3]
    assert resources._robots_per_step(config) == 4 * 2 + 3 * 3 + 3 * 5
