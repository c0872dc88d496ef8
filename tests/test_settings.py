"""Settings declared once (issue 14 A): a declared field is checked, becomes a flag with its help and range,
and appears in the docs' table, with nothing else edited."""
import argparse
from dataclasses import dataclass
from pathlib import Path

import pytest

from warehouse import settings
from warehouse.settings import SettingError, add_flags, check_settings, field_help, flags, given, markdown_table, setting
from agents.trainer import TrainConfig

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
    with pytest.raises(SettingError, match=r"warp must be a number in \[0.0, 9.0\], got -1") as refused:
        check_settings(Extended(warp=-1.0))
    assert refused.value.field == "warp"
    with pytest.raises(SettingError, match="crew must be an integer from 1 to 12, got True"):
        check_settings(Extended(crew=True))


def test_a_declared_setting_appears_in_the_docs_table_and_the_help_lines():
    assert "| `warp` | `--warp` | `1.5` | [0.0, 9.0] | how fast the warehouse warps |" in markdown_table(Extended)
    assert field_help(Extended)["crew"] == "robots on the night shift" and flags(Extended)["crew"] == "--crew"


def test_every_training_setting_can_be_set_from_the_command_line():
    from agents.train import build_parser

    text = build_parser().format_help()
    missing = [f"{name} ({flag})" for name, flag in flags(TrainConfig).items() if flag not in text]
    assert not missing and set(flags(TrainConfig)) == set(field_help(TrainConfig))


def test_the_readme_and_the_app_show_the_declared_table():
    from appkit.docs import how_it_works_markdown

    table = markdown_table(TrainConfig)
    assert table in (ROOT / "README.md").read_text(), "run `python -m agents.trainer` and paste it in the README"
    assert table in how_it_works_markdown()


def test_the_app_explains_ppo_with_the_trainers_own_defaults():
    from appkit.docs import how_it_works_markdown

    text, defaults = how_it_works_markdown(), TrainConfig()
    assert f"$\\gamma = {defaults.gamma:g}$" in text and f"\\epsilon = {defaults.clip:g}$$" in text
    assert f"c_v = {defaults.value_coef:g}$" in text and "<<" not in text


def test_a_cli_error_names_the_flag_by_the_errors_field_not_its_first_word(tmp_path, capsys):
    from agents.train import main

    assert main(["--robots", "81", "--out", str(tmp_path / "m.pt")]) == 2  # "layout 'classic': 81 robots..."
    assert capsys.readouterr().err.startswith("error: argument --robots: layout 'classic': 81 robots do not fit")


def test_the_seed_range_is_said_once():
    from agents import evaluate, trainer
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
    for name in ("n_robots", "layout", "task", "max_steps", "map_pool", "solver_features", "view", "view_channels"):
        assert train[name] == world[name], name
        assert TrainConfig.__dataclass_fields__[name].default == WorldConfig.__dataclass_fields__[name].default
