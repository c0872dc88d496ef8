"""agents/experiments/overrides.py: TrainConfig settings given as KEY=VALUE text, each value read as its
field's type, every error a ValueError that names the field (other tests: test_cli.py, test_cli_hardening.py
through the train CLI's --set)."""
import pytest

from agents.experiments.overrides import check_field, field_types, optional_fields, parse_overrides, split_pair, typed
from agents.learners.trainer import TrainConfig


def test_each_value_is_read_as_its_fields_type():
    got = parse_overrides(["lr=0.001", "n_envs=8", "anneal_lr=yes", "layouts=classic,random-12x12-s1", "robot_counts=4,8",
                           "target_kl=none", "arch=shared"])
    assert got == {"lr": 0.001, "n_envs": 8, "anneal_lr": True, "layouts": ("classic", "random-12x12-s1"),
                   "robot_counts": (4, 8), "target_kl": None, "arch": "shared"}
    assert type(got["n_envs"]) is int and type(got["lr"]) is float  # "8" as 8, not 8.0 or "8"
    assert all(type(n) is int for n in got["robot_counts"])  # a list of robot counts holds ints
    # the parsed values make a config that validates
    TrainConfig(**got).validate()


def test_field_types_read_the_annotation_an_optional_field_as_what_it_holds():
    types = field_types()
    assert set(types) == {f for f in TrainConfig.__dataclass_fields__}
    assert types["max_steps"] is int and types["time_budget_s"] is float  # 'int | None', 'float | None'
    assert types["init_checkpoint"] is str and types["layout"] is str
    assert types["solver_features"] is bool and types["view_channels"] is tuple
    assert "seed" not in field_types(exclude=("seed",))


def test_optional_fields_are_exactly_those_that_take_none():
    optional = optional_fields()
    assert {"target_kl", "robot_counts", "max_steps", "total_timesteps", "init_checkpoint"} <= optional
    assert not optional & {"lr", "n_envs", "layout", "anneal_lr", "seed"}


@pytest.mark.parametrize("text, expected", [("true", True), ("1", True), ("YES", True), ("False", False),
                                             ("0", False), ("no", False)])
def test_a_bool_takes_the_usual_words_in_any_case(text, expected):
    assert typed("anneal_lr", text) is expected


@pytest.mark.parametrize("pair, says", [
    ("anneal_lr=maybe", "anneal_lr must be true or false, got 'maybe'"),
    ("n_envs=1.5", "n_envs must be an int, got '1.5'"),
    ("lr=fast", "lr must be a float, got 'fast'"),
    ("lr=", "lr must be a float, got ''"),
    ("n_envs=none", "n_envs must be an int, got 'none'"),  # only an optional field takes none
])
def test_a_value_of_the_wrong_type_is_refused_naming_the_field(pair, says):
    with pytest.raises(ValueError) as err:
        parse_overrides([pair])
    assert says in str(err.value)


def test_none_is_text_for_a_str_field_that_does_not_take_none():
    assert parse_overrides(["layout=none"]) == {"layout": "none"}  # (TrainConfig.validate refuses the map)
    assert parse_overrides(["init_checkpoint=None"]) == {"init_checkpoint": None}


def test_an_unknown_field_is_refused_listing_what_the_flag_takes():
    with pytest.raises(ValueError, match="unknown TrainConfig field 'learning_rate'; --grid takes: ") as err:
        parse_overrides(["learning_rate=0.1"], flag="--grid")
    assert "lr" in str(err.value) and "n_envs" in str(err.value)


def test_a_field_set_elsewhere_is_refused_naming_what_sets_it():
    with pytest.raises(ValueError, match="seed is set by --seeds, not --set"):
        parse_overrides(["seed=3"], exclude={"seed": "--seeds"})
    assert check_field("lr", "--set", {"seed": "--seeds"}) is float
    assert check_field("seed", "--set") is int  # not excluded: an ordinary int field


@pytest.mark.parametrize("pair", ["lr", "=0.1", ""])
def test_a_pair_needs_a_key_and_an_equals_sign(pair):
    with pytest.raises(ValueError, match="is not KEY=VALUE"):
        split_pair(pair)


def test_a_value_may_hold_an_equals_sign_only_the_first_splits():
    assert split_pair("init_checkpoint=runs/a=b.pt") == ("init_checkpoint", "runs/a=b.pt")
    assert parse_overrides(["init_checkpoint=runs/a=b.pt"]) == {"init_checkpoint": "runs/a=b.pt"}


def test_a_tuple_keeps_names_as_text_and_digits_as_ints():
    assert typed("view_channels", "shelf,robot") == ("shelf", "robot")
    assert typed("robot_counts", "2,16") == (2, 16)
