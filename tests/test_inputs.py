"""appkit/inputs.py: the checks of handler inputs (raw request values: JSON numbers, their text, bools from
scripts), each refusal a gr.Error naming the field, its range and the value (other tests, through the handlers:
test_app.py, test_app_attacks.py, test_controls.py)."""
import gradio as gr
import pytest

from appkit.inputs import Refusal, choice, flag, integer, real, robots_fit
from warehouse.layouts import get_layout


def refused(fn, *args) -> str:
    with pytest.raises(Refusal) as err:
        fn(*args)
    return err.value.message  # (str() of a gr.Error is its message's repr)


def test_a_refusal_is_a_gradio_error_said_without_a_traceback():
    err = Refusal("robots must be from 1 to 12")
    assert isinstance(err, gr.Error) and err.print_exception is False
    assert err.message == "robots must be from 1 to 12"
    assert Refusal("x", print_exception=True).print_exception is True  # a caller may still ask for one


@pytest.mark.parametrize("value, expected", [(3, 3), (3.0, 3), ("3", 3), (" 12 ", 12), ("1e1", 10)])
def test_a_whole_number_is_taken_as_an_int_however_it_is_sent(value, expected):
    got = integer(value, "robots", (1, 12))
    assert got == expected and type(got) is int


@pytest.mark.parametrize("value, says", [
    (0, "robots must be from 1 to 12, got 0"),
    (13, "robots must be from 1 to 12, got 13"),
    ("13", "robots must be from 1 to 12, got 13"),
    (2.5, "robots must be an integer from 1 to 12, got 2.5"),
    ("nan", "robots must be an integer from 1 to 12, got nan"),
    ("inf", "robots must be an integer from 1 to 12, got inf"),
    ("four", "robots must be a number, got 'four'"),
    (True, "robots must be a number, got True"),  # a bool is not a count
    (None, "robots must be a number, got None"),
    ([4], "robots must be a number, got [4]"),
    (10**400, "robots must be from 1 to 12, got an integer of 401 digits"),
])
def test_a_bad_count_is_refused_naming_the_field_the_range_and_the_value(value, says):
    assert refused(integer, value, "robots", (1, 12)) == says


@pytest.mark.parametrize("value, expected", [(0.5, 0.5), ("0.25", 0.25), (1, 1.0), ("1", 1.0), (0, 0.0)])
def test_a_real_takes_numbers_and_their_text(value, expected):
    got = real(value, "load", (0.0, 1.0))
    assert got == expected and type(got) is float


@pytest.mark.parametrize("value, says", [
    (1.5, "load must be from 0 to 1, got 1.5"),
    (-0.1, "load must be from 0 to 1, got -0.1"),
    ("nan", "load must be a finite number from 0 to 1, got nan"),
    (float("inf"), "load must be a finite number from 0 to 1, got inf"),
    (10**400, "load must be from 0 to 1, got an integer of 401 digits"),  # out of range, not "not a number"
    ("", "load must be a number, got ''"),
    (False, "load must be a number, got False"),
])
def test_a_bad_real_is_refused_naming_the_field(value, says):
    assert refused(real, value, "load", (0.0, 1.0)) == says


def test_a_choice_is_one_of_the_options_exactly():
    assert choice("pibt", "strategy", ["greedy", "pibt"]) == "pibt"
    assert refused(choice, "PIBT", "strategy", ("greedy", "pibt")) == \
        "strategy must be one of 'greedy', 'pibt'; got 'PIBT'"
    assert "got 3" in refused(choice, 3, "strategy", ("greedy",))
    assert choice("b", "x", (o for o in "ab")) == "b"  # any iterable of options


@pytest.mark.parametrize("value, expected", [(True, True), (False, False), (1, True), (0, False), (1.0, True),
                                             ("true", True), (" FALSE ", False)])
def test_a_checkbox_takes_a_bool_or_what_a_script_sends_for_one(value, expected):
    assert flag(value, "shield") is expected


@pytest.mark.parametrize("value", [2, -1, 0.5, "yes", "", None, [True]])
def test_anything_else_is_not_a_checkbox(value):
    assert refused(flag, value, "shield").startswith("shield must be true or false, got ")


def test_robots_that_fit_pass_and_others_are_refused_naming_the_robots_field():
    robots_fit(4, "classic")
    robots_fit(len(get_layout("classic").free_cells), "classic")  # every free cell taken
    assert refused(robots_fit, len(get_layout("classic").free_cells) + 1, "classic").startswith("robots: ")
    assert refused(robots_fit, 0, "classic").startswith("robots: ")


def test_on_a_cleaning_map_a_robot_needs_a_clean_cell_to_start_on():
    paper = get_layout("paper12")
    clean = len(paper.free_cells) - len(paper.dirty_cells)
    robots_fit(clean, "paper12")
    says = refused(robots_fit, clean + 1, "paper12")
    assert says.startswith("robots: ") and f"{clean} clean cells" in says


def test_an_unknown_map_is_not_a_refusal_of_the_robots():
    with pytest.raises(ValueError, match="unknown layout"):
        robots_fit(4, "moon")
