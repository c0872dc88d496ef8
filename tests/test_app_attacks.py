"""The live app against a hostile client (issue 15), all on 127.0.0.1: each attack is refused or
harmless, and a good request from the same client is served after it."""
import json
import re
import shutil
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer

import httpx
import pytest
from conftest import client, serve_app, sim_args, tiny_checkpoint, train_args

from appkit import settings

pytestmark = pytest.mark.slow  # a live server under attack

PER_SESSION = 2  # the queue's share per session in this server (settings.MAX_QUEUED_PER_SESSION)
GRADIO_CAPACITY = 5  # Gradio keeps this many sessions' gr.State; older ones it drops without a word


@pytest.fixture(scope="module")
def app(shipped_dir, free_port, tmp_path_factory):
    models = tmp_path_factory.mktemp("attack-models")
    for path in shipped_dir.glob("*.pt"):
        shutil.copyfile(path, models / path.name)
    patch = pytest.MonkeyPatch()
    patch.setattr(settings, "MAX_QUEUED_PER_SESSION", PER_SESSION)
    try:
        with serve_app(models, free_port, state_session_capacity=GRADIO_CAPACITY) as url:
            yield url, {d["api_name"]: i for i, d in enumerate(httpx.get(url + "config").json()["dependencies"])
                        if d.get("api_name")}
    finally:
        patch.undo()


def join(url, fn_index, data, session_hash):
    return httpx.post(url + "gradio_api/queue/join", json={"data": data, "fn_index": fn_index,
                                                          "session_hash": session_hash}, timeout=10)


def events(url, session_hash, until: int, timeout=30.0) -> list[dict]:
    """The queue's messages to `session_hash` until `until` events completed."""
    messages, done = [], 0
    with httpx.stream("GET", url + "gradio_api/queue/data", params={"session_hash": session_hash},
                      timeout=timeout) as stream:
        for line in stream.iter_lines():
            if line.startswith("data:"):
                message = json.loads(line[5:])
                messages.append(message)
                done += message.get("msg") == "process_completed"
                if done >= until:
                    break
    return messages


def bench_data(episodes=2):
    return [2, "classic", 0, episodes, 10, 0, None]


def test_the_run_side_door_is_closed_and_the_queue_still_serves(app):
    url, _ = app
    refused = httpx.post(url + "gradio_api/run/benchmark", json={"data": bench_data()}, timeout=30)
    assert refused.status_code == 404 and "join the queue" in refused.text
    result = client(url).predict(*bench_data()[:-1], api_name="/benchmark")
    assert "2 robots on classic" in result[2]


def test_one_page_holds_only_its_share_of_the_queue(app):
    url, fns = app
    codes = [join(url, fns["benchmark"], bench_data(episodes=50), "greedy-page").status_code for _ in range(6)]
    # one runs at once (the benchmark's limit), PER_SESSION wait, the next are told the queue is full for them
    # (later ones may get in again as the first ones finish)
    assert codes[:PER_SESSION] == [200] * PER_SESSION and 503 in codes[PER_SESSION:PER_SESSION + 2], codes
    other = client(url).predict(*bench_data()[:-1], api_name="/benchmark")  # another page is still served
    assert "2 robots on classic" in other[2]
    events(url, "greedy-page", until=codes.count(200), timeout=120)


def test_a_flood_of_fresh_sessions_leaves_a_users_model_playable(app):
    url, fns = app
    user = client(url)
    user.predict(**train_args(budget=400, budget_kind="timesteps"), api_name="/train")
    for i in range(4 * GRADIO_CAPACITY):  # each a fresh session hash: Gradio drops the user's gr.State
        assert join(url, fns["stop_training"], [None], f"flood-{i}").status_code == 200
    for i in range(4 * GRADIO_CAPACITY):
        events(url, f"flood-{i}", until=1)
    result = user.predict(**sim_args(strategy=settings.SESSION_STRATEGY, robots=2, steps=10, fps=30),
                          api_name="/simulate")
    assert "independent model" in result[2]  # the model it trained still plays


class Hits(BaseHTTPRequestHandler):
    seen: list = []

    def do_GET(self):
        Hits.seen.append(self.path)
        self.send_response(204)
        self.end_headers()

    def log_message(self, *args):
        pass


def uploaded(url, path) -> str:
    """Send a file to Gradio's upload route; its path on the server."""
    with open(path, "rb") as f:
        return httpx.post(url + "gradio_api/upload", files={"files": (path.name, f)}, timeout=30).json()[0]


def test_markup_in_an_uploaded_files_name_is_shown_as_text(app, tmp_path):
    url, fns = app
    name = "![x](http://127.0.0.1:9/hit)<img src=http://127.0.0.1:9/img>.pt"  # the client names the file
    server_path = uploaded(url, tiny_checkpoint(tmp_path / "m.pt"))
    file = {"path": server_path, "orig_name": name, "meta": {"_type": "gradio.FileData"}}
    assert join(url, fns["upload_model"], [file, None], "markup-page").status_code == 200
    done = [m for m in events(url, "markup-page", until=1) if m.get("msg") == "process_completed"][0]
    status = done["output"]["data"][0]
    # escaped: Markdown shows the characters and links nothing
    assert not re.search(r"(?<!\\)!(?<!\\)\[", status) and not re.search(r"(?<!\\)<img", status), status
    assert "\\!\\[x\\]" in status and "Uploaded" in status


def test_an_address_given_as_the_upload_is_refused_and_a_real_upload_works(app, tmp_path):
    url, fns = app
    listener = HTTPServer(("127.0.0.1", 0), Hits)
    threading.Thread(target=listener.serve_forever, daemon=True).start()
    try:  # Gradio would fetch the file from the server before any handler runs: the queue refuses it
        file = {"path": f"http://127.0.0.1:{listener.server_port}/model.pt", "meta": {"_type": "gradio.FileData"}}
        refused = join(url, fns["upload_model"], [file, None], "address-page")
        assert refused.status_code == 400 and "not given as an address" in refused.text
    finally:
        listener.shutdown()
    assert Hits.seen == []
    from gradio_client import handle_file
    result = client(url).predict(handle_file(str(tiny_checkpoint(tmp_path / "m.pt"))), api_name="/upload_model")
    assert "Uploaded" in result[0]
