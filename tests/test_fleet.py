"""appkit/tabs/fleet.py's own functions: the families in words, the fewest episodes, the family controls, the input
checks, which curves a session gets (curve_makers), the table's ratio column, and the curve's progress. (The live
curve against real evaluations, bad inputs through the handler and the shipped figure: test_app.py.)"""
import gradio as gr
import pytest
from conftest import tiny_checkpoint

from agents.experiments.coordination import FAMILIES
from agents.learners.checkpoint import load_checkpoint
from agents.policies import make_policy
from appkit import settings
from appkit.server.session import Session, SessionModel
from appkit.tabs import fleet


def with_model(session, path, number=1):
    session.keep_model(SessionModel(number, path, load_checkpoint(path)[1]))
    return session


def test_the_families_in_words_come_from_their_declaration():
    text = fleet.families_text()
    unseen = FAMILIES["unseen"]
    assert "**classic** (the classic map, 2 to 16 robots, 100-step episodes)" in text
    assert f"**unseen** ({len(unseen.layouts)} random maps no shipped model trained on, {unseen.robots[0]} to " \
           f"{unseen.robots[-1]} robots, {unseen.steps}-step episodes)" in text
    assert text.count("; ") == len(FAMILIES) - 1


def test_a_point_needs_an_episode_on_each_map_of_its_family():
    assert fleet.episodes_low("classic") == settings.FLEET_EPISODES[0] == 1
    assert fleet.episodes_low("unseen") == len(FAMILIES["unseen"].layouts) == 10


def test_family_controls_leave_the_page_alone_for_a_bad_family_and_mend_a_bad_count():
    assert all(isinstance(v, dict) and v.get("__type__") == "update" and len(v) == 1
               for v in fleet.family_controls("moon", 3))  # both skipped
    robots, episodes = fleet.family_controls("wide", "lots")
    assert robots.value == list(FAMILIES["wide"].robots) and episodes.value == 1  # a bad count: the low end
    assert fleet.family_controls("unseen", 14)[1].value == 14


def test_check_inputs_sorts_and_dedups_the_counts_and_takes_a_single_one():
    assert fleet.check_inputs("classic", [8, 2, 8, "4"], 3, 5) == ("classic", (2, 4, 8), 3, 5)
    assert fleet.check_inputs("wide", 16, 2, 0) == ("wide", (16,), 2, 0)  # one count from a script
    assert fleet.check_inputs("wide", "32", 2, 0)[1] == (32,)
    with pytest.raises(gr.Error, match="robot counts must be one or more of 2, 4, 8, 12, 16"):
        fleet.check_inputs("classic", True, 3, 0)  # a bool is no count
    with pytest.raises(gr.Error, match="robot counts must be one or more"):
        fleet.check_inputs("classic", {"a": 1}, 3, 0)


def row(robots, policy, deliveries, family="classic"):
    return dict(family=family, robots=robots, policy=policy, episodes=4, deliveries_mean=deliveries,
                deliveries_p10=deliveries - 1.04, deliveries_p90=deliveries + 1.06, collisions_mean=0.25)


def test_the_table_compares_each_point_with_pibt_at_its_own_fleet_size():
    rows = [row(2, fleet.REFERENCE, 4.0), row(2, "BFS solver", 3.0), row(4, fleet.REFERENCE, 8.0),
            row(4, "BFS solver", 2.0), row(8, "BFS solver", 1.0)]  # no PIBT point at 8 robots
    table = fleet.table(rows)
    assert list(table.columns) == list(fleet.COLUMNS)
    ratio = table[f"vs {fleet.REFERENCE}"].tolist()
    assert ratio[:4] == [1.0, 0.75, 1.0, 0.25] and ratio[4] != ratio[4]  # NaN where there is nothing to compare
    first = table.iloc[1]
    assert (first["deliveries p10"], first["deliveries p90"], first["collisions mean"]) == (2.0, 4.1, 0.2)
    assert list(fleet.table([]).columns) == list(fleet.COLUMNS)


def test_without_shipped_models_the_curves_are_the_baselines_and_a_note(no_shipped):
    makers, notes = fleet.curve_makers(0, Session())
    assert list(makers) == ["BFS solver", fleet.REFERENCE]
    assert len(notes) == 1 and "view.pt is not in" in notes[0]  # said once, not once per curve
    assert makers[fleet.REFERENCE]().name == "pibt"  # each call a fresh policy
    assert makers[fleet.REFERENCE]() is not makers[fleet.REFERENCE]()


def test_a_sessions_shared_delivery_model_gets_a_curve_an_independent_one_does_not(no_shipped, tmp_path):
    shared = with_model(Session(), tiny_checkpoint(tmp_path / "shared.pt", arch="shared"))
    assert settings.SESSION_STRATEGY in fleet.curve_makers(0, shared)[0]  # one network drives every fleet size
    independent = with_model(Session(), tiny_checkpoint(tmp_path / "ind.pt"))
    assert settings.SESSION_STRATEGY not in fleet.curve_makers(0, independent)[0]
    uploaded = Session()
    uploaded.upload_path = tiny_checkpoint(tmp_path / "up.pt", arch="shared")
    uploaded.upload_meta = load_checkpoint(uploaded.upload_path)[1]
    makers, _ = fleet.curve_makers(0, uploaded)
    assert settings.UPLOADED_STRATEGY in makers and makers[settings.UPLOADED_STRATEGY]() is not None


def test_the_curve_grows_point_by_point_and_gives_the_session_once(no_shipped):
    session = Session()
    makers = {fleet.REFERENCE: lambda: make_policy("pibt")}
    shown = list(fleet._curve_points("classic", (2, 4), 1, 0, makers, ["a note"], session))
    assert len(shown) == 2
    assert list(shown[0].table["robots"]) == [2] and list(shown[1].table["robots"]) == [2, 4]
    assert "1 of 2 fleet sizes; computing…" in shown[0].notes and "2 of 2 fleet sizes done." in shown[1].notes
    assert "- a note" in shown[1].notes
    assert shown[0].state is session and shown[1].state == gr.skip()


def test_a_failing_point_is_said_naming_the_fleet_size(no_shipped):
    def broken():
        raise RuntimeError("no policy today")

    points = fleet._curve_points("classic", (2,), 1, 0, {"broken": broken}, [], Session())
    with pytest.raises(gr.Error, match="The fleet curve stopped at 2 robots: .*no policy today"):
        next(points)
