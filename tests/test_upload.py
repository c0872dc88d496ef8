"""appkit/tabs/upload.py's own functions: where an upload is (_source), the size and robot-count checks, the room
for session files, the session's own copy (and none left after a refusal), the status line, and a second upload
replacing the first. (A refused upload on the page: test_app.py; uploads through the live server and hostile
files: test_robustness.py, test_checkpoint_attacks.py.)"""
from pathlib import Path

import gradio as gr
import pytest
from conftest import tiny_checkpoint

from appkit import settings
from appkit.server import session as session_mod
from appkit.server.session import Session, SessionStore
from appkit.tabs import upload


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("uploads")
    return {"independent": tiny_checkpoint(folder / "ind2.pt"),
            "shared": tiny_checkpoint(folder / "shared.pt", arch="shared")}


@pytest.fixture(autouse=True)
def own_store(monkeypatch):
    monkeypatch.setattr(session_mod, "STORE", SessionStore(capacity=20, idle_s=3600, new_per_minute=10**9))


def test_the_source_of_each_form_a_request_uses(tmp_path):
    assert upload._source({"path": "/tmp/gradio/x/abc.pt", "orig_name": "mine.pt"}) == (Path("/tmp/gradio/x/abc.pt"),
                                                                                         "mine.pt")
    assert upload._source({"path": "/tmp/a.pt", "orig_name": ""}) == (Path("/tmp/a.pt"), "a.pt")  # no name: the file's
    assert upload._source("/tmp/b.pt") == (Path("/tmp/b.pt"), "b.pt")
    assert upload._source(tmp_path / "c.pt") == (tmp_path / "c.pt", "c.pt")


@pytest.mark.parametrize("file", [None, 3, "", {"orig_name": "x.pt"}, {"path": ""}, {"path": 5}, ["/tmp/a.pt"]])
def test_anything_but_a_file_is_refused(file):
    with pytest.raises(gr.Error, match=r"model file must be an uploaded checkpoint file \(\.pt\)"):
        upload._source(file)


@pytest.mark.parametrize("file", ["http://127.0.0.1:9/m.pt", {"path": "file:///etc/passwd"}])
def test_a_file_given_as_an_address_is_refused(file):
    with pytest.raises(gr.Error, match="must be uploaded to this server, not given as an address"):
        upload._source(file)


def test_the_size_checks(tmp_path, monkeypatch):
    with pytest.raises(gr.Error, match="'gone.pt' was not received"):
        upload.check_size(tmp_path / "gone.pt", "gone.pt")
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(gr.Error, match="'empty.pt' is empty, not a checkpoint"):
        upload.check_size(empty, "empty.pt")
    big = tmp_path / "big.pt"
    big.write_bytes(b"x" * 2048)
    monkeypatch.setattr(settings, "MAX_UPLOAD_BYTES", 1024)
    with pytest.raises(gr.Error, match=r"'big.pt' is 0\.0 MB, over this server's 0\.0 MB limit"):
        upload.check_size(big, "big.pt")
    monkeypatch.setattr(settings, "MAX_UPLOAD_BYTES", 2048)
    upload.check_size(big, "big.pt")  # at the limit: fine


def test_an_independent_model_must_be_for_a_fleet_the_app_trains():
    low, high = settings.ROBOTS
    upload.check_model({"n_robots": None}, "m.pt")
    upload.check_model({"n_robots": low}, "m.pt")
    upload.check_model({"n_robots": high}, "m.pt")
    with pytest.raises(gr.Error, match=f"one network per robot for {high + 1} robots; this app runs {low} to {high}"):
        upload.check_model({"n_robots": high + 1}, "m.pt")
    with pytest.raises(gr.Error, match="for 1 robots"):
        upload.check_model({"n_robots": 1}, "m.pt")


def test_the_room_for_all_sessions_files_is_checked(monkeypatch):
    session = session_mod.STORE.get("someone")
    session.next_file("m", ".pt").write_bytes(b"x" * 600)
    monkeypatch.setattr(settings, "MAX_SESSION_BYTES", 1000)
    upload.check_room(Session(), 400)  # 600 + 400: just fits
    with pytest.raises(gr.Error, match="room for models .* is full"):
        upload.check_room(Session(), 401)


def test_an_upload_is_the_sessions_own_copy_and_says_what_it_is(files):
    session = Session()
    status, dropdown, state = upload.upload_model({"path": str(files["independent"]), "orig_name": "My*model.pt"},
                                                  session)
    assert state is session and session.upload_name == "My*model.pt"
    assert session.upload_path.parent == session.dir and session.upload_path != files["independent"]
    assert session.upload_path.read_bytes() == files["independent"].read_bytes()
    assert session.upload_meta["n_robots"] == 2
    assert status.startswith(r"Uploaded **My\*model.pt**: an independent model for 2 robots, ")  # escaped
    assert status.endswith(f"on classic. Pick **{settings.UPLOADED_STRATEGY}** to watch it.")
    assert dropdown.value == settings.UPLOADED_STRATEGY


def test_a_second_upload_replaces_the_first_and_its_file(files):
    session = Session()
    upload.upload_model(str(files["independent"]), session)
    first = session.upload_path
    status, _, _ = upload.upload_model(str(files["shared"]), session)
    assert session.upload_path != first and not first.exists() and session.upload_path.exists()
    assert "a shared model for any number of robots (shared)" in status


def test_a_delivery_model_uploaded_on_a_cleaning_map_says_where_it_plays(files):
    session = Session()
    session.map_task = "cleaning"
    status, dropdown, _ = upload.upload_model(str(files["shared"]), session)
    assert status.endswith(f"to watch it, on a delivery map ({', '.join(settings.TASK_LAYOUTS['delivery'])}).")
    assert settings.UPLOADED_STRATEGY not in [value for _, value in dropdown.choices]  # not offered on this map


def test_a_refused_file_leaves_no_copy_and_keeps_the_previous_model(files, tmp_path):
    session = Session()
    upload.upload_model(str(files["shared"]), session)
    kept = session.upload_path
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model at all")
    with pytest.raises(gr.Error, match="The uploaded file is not a usable model: junk.pt"):
        upload.upload_model(str(junk), session)
    assert session.upload_path == kept and kept.exists()
    assert sorted(p.name for p in session.dir.iterdir()) == [kept.name]  # the refused copy is gone
    assert str(session.dir) not in str(session.upload_name)


def test_a_model_for_too_many_robots_is_refused_after_reading_and_its_copy_removed(tmp_path):
    many = tiny_checkpoint(tmp_path / "many.pt", n_robots=settings.ROBOTS[1] + 1)
    session = Session()
    with pytest.raises(gr.Error, match=f"for {settings.ROBOTS[1] + 1} robots; this app runs"):
        upload.upload_model(str(many), session)
    assert session.upload_path is None and list(session.dir.iterdir()) == []


def test_on_the_page_a_refusal_says_the_earlier_model_stays(files, tmp_path):
    session = Session()
    upload.upload_model(str(files["shared"]), session)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.warns(UserWarning, match="empty"):
        shown = upload.upload_on_page(str(empty), session)
    assert shown.status.endswith(f"(**{settings.UPLOADED_STRATEGY}** stays the model uploaded before.)")
    assert shown.upload is None
    good = upload.upload_on_page(str(files["shared"]), session)
    assert good.status.startswith("Uploaded **shared.pt**") and good.state is session and good.upload == gr.skip()


def test_a_name_with_a_formula_and_line_breaks_is_shown_as_one_line_of_text(files, tmp_path):
    # '$$...$$' was typeset by the status box and CR/LF reached its Markdown
    from appkit import ui

    name = "$$\\frac{a}{b}$$\r\n# heading\u2028.pt"
    status = upload.upload_model({"path": str(files["independent"]), "orig_name": name}, Session())[0]
    assert "\r" not in status and "\n" not in status and "\u2028" not in status
    assert r"\# heading" in status  # escaped, on the one line
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.warns(UserWarning, match="empty"):
        refused = upload.upload_on_page({"path": str(empty), "orig_name": name}, Session()).status
    assert "\r" not in refused and "\n" not in refused
    boxes = [b for b in ui.build_demo().blocks.values() if isinstance(b, gr.Markdown)]
    typesetting = [b.elem_id for b in boxes if b.latex_delimiters]
    assert typesetting == ["how-it-works"]  # every other box shows its text as text, dollars and all
