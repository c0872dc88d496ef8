"""A page reload (issue 14 B1): the tab's token brings the new page back to its Session, whose training
went on meanwhile; a run that no page watches stops after the grace time, keeping its model."""
import time

import pytest
from conftest import FAST_RUNS

from appkit import settings
from appkit.server import session as session_mod
from appkit.server.session import SessionStore
from appkit.tabs import training


class Request:  # what Gradio passes: the page's session hash (and its client)
    def __init__(self, session_hash):
        self.session_hash = session_hash
        self.client = type("Client", (), {"host": "127.0.0.1"})()
        self.headers = {}


@pytest.fixture(autouse=True)
def fast_runs(monkeypatch):
    monkeypatch.setattr(training, "RUN_DEFAULTS", FAST_RUNS)
    store = SessionStore(capacity=50, idle_s=3600, new_per_minute=10**9)
    monkeypatch.setattr(session_mod, "STORE", store)
    return store


def train(request, budget=60):
    return training.train(2, "classic", 0, "shared", False, "seconds", budget, 2.5e-3, 0.01, 0, False, None, request)


def until(predicate, seconds=10.0):
    deadline = time.monotonic() + seconds
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.02)
    return predicate()


def test_a_new_tab_gets_a_token_that_its_first_session_takes(fast_runs):
    store = fast_runs
    session, token, again = store.attach("", "page-1")
    assert session is None and len(token) == 32 and not again and len(store) == 0  # a page view makes no Session
    mine = store.get("page-1")
    assert mine.token == token
    back, same, again = store.attach(token, "page-2")  # the tab reloaded: a new hash, the same Session
    assert back is mine and same == token and again and store.find("page-2") is mine and len(store) == 1


def test_only_tokens_the_server_made_are_taken_back(fast_runs):
    store = fast_runs
    mine = store.get("page-1")
    for forged in ("x" * 32, "0" * 32, "", None, 42, "../../etc"):
        session, token, again = store.attach(forged, "page-2")
        assert session is None and not again and token != forged
    assert store.find("page-2") is None and mine.token is None


def test_the_old_pages_unload_and_dropped_state_leave_the_reloaded_page_alone(fast_runs):
    store = fast_runs
    store.attach("", "old")
    gen = train(Request("old"))
    session = next(gen)[-1]
    _, token, _ = store.attach(session.token, "new")
    rerun = training.reattach(None, Request("new"))
    first = next(rerun)
    assert first[0].startswith(("Starting", "Training run"))
    session_mod.on_unload(Request("old"))  # the old page's unload comes after the new page attached
    gen.close()  # and Gradio closes the old page's stream
    run = session.training
    assert until(lambda: len(run.records) >= 3) and not run.stop_requested  # it goes on, watched by the new page
    session_mod.on_state_deleted(session)  # an hour later Gradio drops the old page's State
    assert not session.closed and store.find("new") is session
    assert "Stopping" in training.stop(None, Request("new"))
    rest = list(rerun)
    assert rest[-1][0].startswith("Stopped by you") and session.model_path.is_file()
    session_mod.on_state_deleted(session)  # the last page's State goes too: now the Session goes
    assert session.closed and store.find("new") is None


def test_a_run_nobody_watches_stops_after_the_grace_time_and_keeps_its_model(fast_runs, monkeypatch):
    monkeypatch.setattr(settings, "RELOAD_GRACE_S", 0.5)
    store = fast_runs
    store.attach("", "page")
    gen = train(Request("page"), budget=120)
    session = next(gen)[-1]
    run = session.training
    assert until(lambda: len(run.records) >= 2)
    session_mod.on_unload(Request("page"))
    gen.close()  # the tab closed and did not come back
    assert not run.stop_requested  # not at once: a reload would find it
    assert training.wait_for(run, 10) and run.stopped_because == "page"
    assert session.model_path.is_file() and "its page was closed" in run.final_text


def test_a_client_without_a_tab_token_stops_its_run_when_its_call_ends(fast_runs):
    gen = train(Request("script"))  # gradio_client never runs the page's load event: no token
    session = next(gen)[-1]
    assert session.token is None
    assert until(lambda: len(session.training.records) >= 1)
    gen.close()
    assert session.training.stop_requested and training.wait_for(session.training, 10)


def test_a_reload_after_the_run_ended_shows_its_result(fast_runs):
    store = fast_runs
    store.attach("", "old")
    outputs = list(training.train(2, "classic", 0, "shared", False, "timesteps", 1600, 2.5e-3, 0.01, 0, False, None,
                                  Request("old")))
    session = outputs[0][-1]
    store.attach(session.token, "new")
    shown = list(training.reattach(None, Request("new")))
    assert len(shown) == 1 and shown[0][0] == outputs[-1][0] and shown[0][0].startswith("Done")
    assert len(shown[0][1].value["data"]) == 2  # the charts again, with their points
    assert shown[0][7].interactive  # the model is still offered for download
