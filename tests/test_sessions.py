"""The session store (issue 15): a flood of fresh session hashes never deletes a user's files; a client
opens only so many sessions a minute; idle sessions expire; stale folders of dead servers are cleared."""
import os
import subprocess
import sys

import gradio as gr
import pytest

from appkit.server import session as session_mod
from appkit.server.session import SessionStore


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


def with_model(session):
    """A session that trained a model (a real file in its folder)."""
    session.model_path = session.next_file("model", ".pt")
    session.model_path.write_bytes(b"weights")
    return session


def test_a_flood_of_fresh_sessions_never_deletes_a_users_model():
    store = SessionStore(capacity=50, idle_s=3600, new_per_minute=10**9)
    users = [with_model(store.get(f"user-{i}", "10.0.0.1")) for i in range(5)]
    for i in range(2000):
        store.get(f"fake-{i}", "10.0.0.2")
    assert all(u.model_path.is_file() and store.find(u.id) is u for u in users)
    assert len(store) <= 50
    assert store.get("user-0", "10.0.0.1") is users[0]  # still theirs, not a fresh one


def test_a_store_full_of_owners_refuses_a_newcomer_and_loses_nothing():
    store = SessionStore(capacity=3, idle_s=3600, new_per_minute=10**9)
    owners = [with_model(store.get(f"u{i}")) for i in range(3)]
    with pytest.raises(gr.Error, match="3 sessions that all have a model"):
        store.get("newcomer")
    assert all(o.model_path.is_file() for o in owners)
    assert store.get("u1") is owners[1]  # the known ones are still served


def test_one_address_holds_only_its_share_and_its_own_oldest_makes_room():
    # 60 new sessions a minute from one address, each with a small upload, filled all 1,000 places in 17 minutes
    clock = Clock()
    store = SessionStore(capacity=10, idle_s=3600, new_per_minute=10**9, clock=clock, per_client=3)
    user = with_model(store.get("user", "10.0.0.1"))
    flood = [with_model(store.get(f"f{i}", "10.6.6.6")) for i in range(3)]
    clock.now += 1
    store.get("f0", "10.6.6.6")  # seen again: f1 is now that address's least recently seen
    late = with_model(store.get("f3", "10.6.6.6"))
    assert store.find("f1") is None and flood[1].closed and not flood[1].model_path.exists()
    assert all(store.find(k) is not None for k in ("f0", "f2", "f3", "user")) and late.model_path.is_file()
    assert store.get("user", "10.0.0.1") is user and user.model_path.is_file()  # another address keeps its own


def test_a_full_store_lets_the_longest_unseen_owner_go_but_never_one_that_runs(monkeypatch):
    clock = Clock()
    store = SessionStore(capacity=3, idle_s=10**6, new_per_minute=10**9, clock=clock, unseen_s=1800)
    owners = [with_model(store.get(f"u{i}", f"10.0.0.{i}")) for i in range(3)]
    monkeypatch.setattr(type(owners[0]), "busy", property(lambda s: s is owners[0]))  # u0 trains
    clock.now += 1000
    store.get("u2")  # seen
    with pytest.raises(gr.Error, match="3 sessions that all have a model"):
        store.get("early")  # nobody unseen for 1800 s yet
    clock.now += 1000  # u0 (training) and u1 unseen for 2000 s, u2 for 1000 s
    store.get("newcomer", "10.0.0.9")
    assert store.find("u1") is None and not owners[1].model_path.exists()
    assert store.find("u0") is owners[0] and store.find("u2") is owners[2]


def test_the_least_recently_seen_empty_session_makes_room():
    clock = Clock()
    store = SessionStore(capacity=3, idle_s=3600, new_per_minute=10**9, clock=clock)
    for name in ("a", "b", "c"):
        store.get(name)
        clock.now += 1
    store.get("a")  # seen again: now b is the oldest
    store.get("d")
    assert store.find("b") is None and store.find("a") is not None


def test_a_client_may_open_only_so_many_sessions_a_minute():
    clock = Clock()
    store = SessionStore(capacity=100, idle_s=3600, new_per_minute=3, clock=clock)
    for i in range(3):
        store.get(f"h{i}", "10.9.9.9")
    with pytest.raises(gr.Error, match="too many new sessions from your address"):
        store.get("h3", "10.9.9.9")
    assert store.get("h0", "10.9.9.9") is store.find("h0")  # its sessions still work
    store.get("other", "10.1.1.1")  # another address is not held back
    clock.now += 61
    store.get("h3", "10.9.9.9")  # a minute later it may again


def test_new_pages_of_one_address_get_tokens_only_within_its_share_a_minute():
    # 4,100 attach calls pushed an honest new tab's token out of the store, so its reload did not reattach
    clock = Clock()
    store = SessionStore(capacity=100, idle_s=3600, new_per_minute=5, clock=clock)
    _, honest, _ = store.attach("", "honest-page", "10.0.0.1")
    tokens = [store.attach("", f"flood-{i}", "10.6.6.6")[1] for i in range(50)]
    assert all(tokens[:5]) and not any(tokens[5:])  # beyond its 5 a minute: no token, nothing kept
    assert len(store._pending) == 6
    session = store.get("honest-page", "10.0.0.1")  # its first action: counted once, at the attach
    assert store.attach(honest, "honest-page-reloaded", "10.0.0.1")[0] is session  # the reload finds it
    clock.now += 61
    assert store.attach("", "flood-late", "10.6.6.6")[1]  # a minute later the address may again


def test_an_idle_session_expires_with_its_files_but_not_while_it_trains():
    clock = Clock()
    store = SessionStore(capacity=100, idle_s=60, new_per_minute=10**9, clock=clock)
    idle, training = with_model(store.get("idle")), with_model(store.get("training"))
    training.training = type("Run", (), {"active": True, "stop": lambda self: None})()
    clock.now += 61
    store.get("someone-new")  # expiry runs when a session is made
    assert store.find("idle") is None and not idle.model_path.exists()
    assert store.find("training") is training and training.model_path.is_file()


def test_stop_and_gif_calls_of_unknown_sessions_make_no_session():
    from appkit.tabs import simulation, training
    before = session_mod.live_sessions()
    for i in range(20):
        request = type("R", (), {"session_hash": f"never-seen-{i}"})()
        training.stop(None, request), simulation.stop(None, request)
        with pytest.raises(gr.Error, match="Run a simulation first"):
            simulation.make_gif(None, request)
    assert session_mod.live_sessions() == before


def test_folders_of_dead_servers_are_cleared_and_live_ones_kept():
    mine = session_mod.Session("own-folder")
    own = mine.dir  # this process's folder exists while the session lives
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = session_mod.SESSIONS_ROOT / dead / "old-session"
    stale.mkdir(parents=True)
    (stale / "model.pt").write_bytes(b"x")
    assert session_mod.clear_stale_session_folders() >= 1
    assert not stale.exists() and own.is_dir()
    assert own.parent.name == str(os.getpid())


def test_close_all_removes_every_sessions_files():
    store = SessionStore(capacity=10, idle_s=3600, new_per_minute=10**9)
    folders = [with_model(store.get(f"s{i}")).dir for i in range(3)]
    store.close_all()
    assert not any(f.exists() for f in folders) and len(store) == 0


def test_a_session_in_use_is_seen_and_does_not_expire(monkeypatch):
    clock = Clock()
    store = SessionStore(capacity=100, idle_s=60, new_per_minute=10**9, clock=clock)
    monkeypatch.setattr(session_mod, "STORE", store)
    request = type("R", (), {"session_hash": "busy-user", "client": None})()
    user = with_model(session_mod.get_session(None, request))
    for _ in range(5):  # every call of the page (its gr.State passed back) counts as seen
        clock.now += 50
        assert session_mod.get_session(user, request) is user
    store.get("newcomer")  # expiry runs: the user was seen 50 s ago, not 250
    assert store.find("busy-user") is user and user.model_path.is_file()


def played(store, session_id, robots=40, steps=20, layout="wide"):
    """A session of `store` whose simulation (PIBT) played to its end."""
    from appkit.tabs import simulation

    session = store.get(session_id, "10.0.0.1")
    for _ in simulation.simulate("PIBT planner", robots, layout, 0, steps, 0, 30, state=session):
        pass
    assert session.recording.finished_s is not None
    return session


def test_a_recording_counts_the_bytes_its_states_hold():
    from appkit.tabs import simulation

    session = played(SessionStore(capacity=10, idle_s=3600, new_per_minute=10**9), "counted", robots=40, steps=20)
    rec = session.recording
    per_state = 40 * 2 * 2 * 2 + 40 + simulation.STATE_OVERHEAD_BYTES  # int16 positions and goals, bool carrying
    assert len(rec.states) == 21 and rec.nbytes == 21 * per_state + 2 * 8 * 20 * 20  # and the floor's counts
    assert rec.nbytes == sum(a.nbytes for s in rec.states for a in s[:3]) + 21 * simulation.STATE_OVERHEAD_BYTES \
        + rec.floor.visits.nbytes + rec.floor.refused.nbytes


def test_the_episodes_kept_stay_within_the_budget_the_oldest_going_first(monkeypatch):
    from appkit import inputs
    from appkit.tabs import simulation

    store = SessionStore(capacity=10, idle_s=3600, new_per_minute=10**9)
    monkeypatch.setattr(session_mod, "STORE", store)
    monkeypatch.setattr(simulation, "STORE", store)
    first = played(store, "first")
    one = first.recording.nbytes
    monkeypatch.setattr(session_mod.settings, "MAX_RECORDING_BYTES", int(2.5 * one))
    second, third = played(store, "second"), played(store, "third")
    assert first.recording is None and first.recording_dropped  # ended longest ago: let go
    assert second.recording is not None and third.recording is not None and not second.recording_dropped
    with pytest.raises(inputs.Refusal, match="no longer kept.*Run it again"):
        simulation.make_gif(first)
    assert simulation.make_gif(second).endswith(".gif")
    # one still playing is never let go, even over the budget; its own run again clears the mark
    third.recording.finished_s = None
    assert store.trim_recordings(0) == 1 and second.recording is None and third.recording is not None
    again = played(store, "first")
    assert again is first and not first.recording_dropped and first.recording is not None
