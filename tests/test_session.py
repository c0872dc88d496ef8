"""appkit/server/session.py's own functions, one at a time: a Session's files and model history, what it owns and
runs, its release and close; the store's pages and tokens; the module's Gradio hooks (get_session, known_session,
attach_page, on_state_deleted) and its folder helpers. (The store under floods, capacity and idle expiry:
test_sessions.py; a page reload end to end: test_app_reload.py.)"""
import os
import subprocess
import sys
import time

import pytest

from appkit import settings
from appkit.server import session as session_mod
from appkit.server.session import PAGES_KEPT, Session, SessionModel, SessionStore


class Request:  # what Gradio passes a handler: the page's session hash and its client
    def __init__(self, session_hash):
        self.session_hash = session_hash
        self.client = type("Client", (), {"host": "127.0.0.1"})()
        self.headers = {}


class Run:  # the part of a TrainingRun (or a Recording) a Session calls
    def __init__(self, active=True):
        self.active, self.calls = active, []

    def stop(self):
        self.calls.append("stop")
        self.active = False

    def page_left(self, page):
        self.calls.append(("page_left", page))

    def release(self):
        self.calls.append("release")


@pytest.fixture
def store(monkeypatch):
    """A store of this test's own, as the module's STORE."""
    fresh = SessionStore(capacity=20, idle_s=3600, new_per_minute=10**9)
    monkeypatch.setattr(session_mod, "STORE", fresh)
    yield fresh
    fresh.close_all()


def model(session, number):
    path = session.next_file(f"model{number}", ".pt")
    path.write_bytes(b"w" * number)
    return SessionModel(number, path, {"n": number}, f"run {number}")


# ----------------------------------------------------------------- Session: files

def test_a_sessions_folder_is_made_on_first_use_under_this_process_folder():
    session = Session()
    assert session._dir is None and session.disk_bytes() == 0  # nothing made until asked
    folder = session.dir
    assert folder.is_dir() and folder.parent == session_mod.SESSIONS_ROOT / str(os.getpid())
    assert session.dir == folder  # the same folder each time
    session.close()
    assert not folder.exists()


def test_next_file_numbers_the_files_in_the_sessions_folder():
    session = Session()
    first, second, gif = session.next_file("m", ".pt"), session.next_file("m", ".pt"), session.next_gif_path()
    assert (first.name, second.name, gif.name) == ("m-1.pt", "m-2.pt", "episode-3.gif")
    assert first.parent == second.parent == session.dir
    session.close()


def test_disk_bytes_counts_every_file_in_the_folder():
    session = Session()
    session.next_file("a", ".pt").write_bytes(b"x" * 100)
    (session.dir / "sub").mkdir()
    (session.dir / "sub" / "b").write_bytes(b"y" * 23)
    assert session.disk_bytes() == 123
    session.close()


def test_a_session_nobody_closes_takes_its_folder_with_it():
    session = Session()
    folder = session.dir
    del session
    import gc

    gc.collect()
    assert not folder.exists()


# ----------------------------------------------------------------- Session: the models it keeps

def test_keep_model_keeps_the_last_few_and_deletes_the_older_files(monkeypatch):
    monkeypatch.setattr(settings, "MODEL_HISTORY", 2)
    session = Session()
    one, two, three = model(session, 1), model(session, 2), model(session, 3)
    assert session.keep_model(one) == [] and session.keep_model(two) == []
    assert session.keep_model(three) == [one]
    assert [m.number for m in session.models] == [2, 3] and session.model_path == three.path
    assert not one.path.exists() and two.path.exists() and three.path.exists()
    assert session.model(2) is two and session.model(1) is None
    session.close()


def test_keeping_a_model_of_the_same_file_again_replaces_it():
    session = Session()
    first = model(session, 1)
    session.keep_model(first)
    again = SessionModel(5, first.path, {"n": 5})
    session.keep_model(again)
    assert session.models == [again] and first.path.exists()  # one entry; its file is not deleted
    session.close()


def test_model_path_and_meta_are_the_latest_models():
    session = Session()
    assert session.model_path is None and session.model_meta is None
    session.model_meta = {"ignored": True}  # no model: nothing to set
    assert session.models == []
    session.model_path = session.dir / "a.pt"  # set with no model: a model numbered 0 without metadata
    assert [(m.number, m.path.name, m.meta) for m in session.models] == [(0, "a.pt", None)]
    session.model_meta = {"n_robots": 2}
    session.model_path = session.dir / "b.pt"  # replaces the latest's path, keeps its metadata
    assert (session.model_path.name, session.model_meta) == ("b.pt", {"n_robots": 2}) and len(session.models) == 1
    session.model_path = None
    assert session.models == []
    session.close()


def test_owns_files_and_files_offered():
    session = Session()
    assert not session.owns_files and session.files_offered() == []
    session.upload_path = session.dir / "up.pt"
    assert session.owns_files and session.files_offered() == []  # an upload is the user's own: not offered back
    session.upload_path, session.last_gif = None, session.dir / "e.gif"
    assert session.owns_files and session.files_offered() == [session.last_gif]
    m = model(session, 1)
    session.keep_model(m)
    assert session.files_offered() == [m.path, session.last_gif]
    session.close()


# ----------------------------------------------------------------- Session: what it runs

def test_busy_while_training_or_a_recent_playback_runs(monkeypatch):
    session = Session()
    assert not session.busy
    session.training = Run(active=True)
    assert session.busy
    session.training.active = False
    assert not session.busy
    playing = type("Rec", (), {"finished_s": None, "started": time.perf_counter()})()
    session.recording = playing
    assert session.busy
    playing.finished_s = 1.0
    assert not session.busy
    # one whose stream was cut and never finished counts as playing only for the server's limit (+ a minute)
    stale = type("Rec", (), {"finished_s": None,
                             "started": time.perf_counter() - settings.MAX_SIMULATION_SECONDS - 61})()
    session.recording = stale
    assert not session.busy


def test_release_of_a_page_without_a_token_stops_its_training_and_frees_it():
    session = Session()
    session.pages = ["p1"]
    run = session.training = Run()
    session.release("p1")
    assert run.calls == ["stop", "release"]


def test_release_of_a_page_with_a_token_leaves_its_training_the_grace_time():
    session = Session()
    session.pages, session.token = ["p1"], "t" * 32
    run = session.training = Run()
    session.release("p1")
    assert run.calls == [("page_left", "p1")] and run.active  # goes on; stops itself unless a page attaches


def test_release_by_an_old_page_after_a_reload_touches_nothing():
    session = Session()
    session.pages = ["old", "new"]
    run = session.training = Run()
    stopped = []
    session.recording = type("Rec", (), {"stop": lambda self: stopped.append(1)})()
    session.release("old")
    assert run.calls == [] and stopped == []
    session.release("new")
    assert run.calls == ["stop", "release"] and stopped == [1]


def test_close_stops_everything_and_removes_the_folder():
    session = Session()
    folder = session.dir
    run = session.training = Run()
    session.recording = type("Rec", (), {"stop": lambda self: None})()
    session.close()
    assert session.closed and session.recording is None and not folder.exists()
    assert run.calls == ["stop", "release"]


# ----------------------------------------------------------------- the store: pages and tokens

def test_a_session_keeps_only_its_last_pages_hashes():
    store = SessionStore(capacity=20, idle_s=3600, new_per_minute=10**9)
    first = store.get("page-0")
    token = store.attach("", "page-0")[1]
    assert store.get("page-0").token == token
    for i in range(1, PAGES_KEPT + 2):  # reloads, each a new hash handing back the tab's token
        got, kept, reloaded = store.attach(token, f"page-{i}")
        assert got is first and kept == token and reloaded
    assert first.pages == [f"page-{i}" for i in range(2, PAGES_KEPT + 2)]
    assert store.find("page-0") is None and store.find("page-1") is None  # long gone
    assert store.find(f"page-{PAGES_KEPT + 1}") is first and len(store) == 1
    assert first.page_count == PAGES_KEPT + 2  # each hash had a gr.State of its own
    store.close_all()


def test_a_page_that_made_work_before_attaching_keeps_its_own_session():
    store = SessionStore(capacity=20, idle_s=3600, new_per_minute=10**9)
    earlier = store.get("a")
    token = store.attach("", "a")[1]
    store.get("a")
    mine = store.get("b")  # the reloaded page's own Session, made before its load event came
    mine.keep_model(model(mine, 1))
    got, kept, reloaded = store.attach(token, "b")
    assert got is mine and kept == mine.token != token and not reloaded
    assert store.find("a") is earlier  # the earlier one is left as it is
    store.close_all()


def test_an_empty_session_of_the_new_page_gives_way_to_the_tabs_own():
    store = SessionStore(capacity=20, idle_s=3600, new_per_minute=10**9)
    earlier = store.get("a")
    token = store.attach("", "a")[1]
    store.get("a")
    empty = store.get("b")
    got, _, reloaded = store.attach(token, "b")
    assert got is earlier and reloaded and empty.closed
    assert store.find("b") is earlier
    store.close_all()


def test_a_made_up_or_malformed_token_is_never_taken_back():
    store = SessionStore(capacity=20, idle_s=3600, new_per_minute=10**9)
    for token in ("0" * 32, "not a token", None, 12):
        got, new_token, reloaded = store.attach(token, f"page-{token}")
        assert got is None and not reloaded and new_token != token and len(new_token) == 32
    store.close_all()


def test_the_stores_files_are_its_sessions_files():
    store = SessionStore(capacity=20, idle_s=3600, new_per_minute=10**9)
    a, b = store.get("a"), store.get("b")
    ma, mb = model(a, 3), model(b, 4)
    a.keep_model(ma)
    b.keep_model(mb)
    b.last_gif = b.next_gif_path()
    b.last_gif.write_bytes(b"g" * 10)
    assert sorted(store.offered_files()) == sorted([ma.path, mb.path, b.last_gif])
    assert store.disk_bytes() == 3 + 4 + 10
    store.discard(a)
    assert store.find("a") is None and store.offered_files() == [mb.path, b.last_gif]
    assert ma.path.exists()  # discard forgets; the caller closes
    a.close()
    store.close_all()


# ----------------------------------------------------------------- the module's hooks

def test_get_session_without_a_browser_session_uses_the_state_or_a_fresh_one(store):
    state = Session()
    assert session_mod.get_session(state) is state
    state.close()
    fresh = session_mod.get_session(state)
    assert fresh is not state and not fresh.closed and len(store) == 0  # direct calls are not registered
    assert session_mod.get_session("not a session") is not None


def test_get_session_with_a_request_is_the_stores_for_its_hash(store):
    first = session_mod.get_session(None, Request("h1"))
    assert session_mod.get_session(Session(), Request("h1")) is first  # the hash wins over a state passed in
    assert session_mod.find_session("h1") is first and session_mod.live_sessions() == 1


def test_known_session_never_makes_one(store):
    assert session_mod.known_session(None, Request("nobody")) is None and len(store) == 0
    assert session_mod.known_session(None) is None
    mine = session_mod.get_session(None, Request("h"))
    assert session_mod.known_session(None, Request("h")) is mine
    state = Session()
    assert session_mod.known_session(state, Request("h")) is state  # a live state first


def test_attach_page_without_a_session_hash_changes_nothing(store):
    assert session_mod.attach_page("x" * 32) == (None, "", False)
    assert session_mod.attach_page("", Request(None)) == (None, "", False)
    assert len(store) == 0


def test_on_unload_releases_the_pages_session(store):
    session = session_mod.get_session(None, Request("h"))
    run = session.training = Run()
    session_mod.on_unload(Request("h"))
    assert run.calls == ["stop", "release"]
    session_mod.on_unload(Request("unknown"))  # no session: nothing to do, nothing made
    assert len(store) == 1


def test_a_session_goes_with_the_last_of_its_pages_states(store):
    session = session_mod.get_session(None, Request("h1"))
    store.attach("", "h1")
    token = session_mod.get_session(None, Request("h1")).token
    store.attach(token, "h2")
    folder = session.dir
    session_mod.on_state_deleted(session)  # the first page's State
    assert not session.closed and store.find("h2") is session
    session_mod.on_state_deleted(session)
    assert session.closed and not folder.exists() and len(store) == 0
    session_mod.on_state_deleted("something else")  # a State of another kind: ignored


# ----------------------------------------------------------------- folders of this process and dead ones

def test_alive_tells_a_running_process_from_a_gone_one():
    assert session_mod._alive(os.getpid())
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    assert not session_mod._alive(child.pid)


def test_only_dead_servers_folders_are_cleared(monkeypatch, tmp_path):
    monkeypatch.setattr(session_mod, "SESSIONS_ROOT", tmp_path / "root")
    assert session_mod.clear_stale_session_folders() == 0  # no root yet
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    for name in (str(os.getpid()), str(child.pid), "not-a-pid"):
        (tmp_path / "root" / name).mkdir(parents=True)
    assert session_mod.clear_stale_session_folders() == 1
    assert sorted(p.name for p in (tmp_path / "root").iterdir()) == sorted([str(os.getpid()), "not-a-pid"])
