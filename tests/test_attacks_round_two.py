"""The live app against the second round of attacks (issue 26), all on 127.0.0.1: each attack is refused or
harmless, and a good request from the same client is served after it."""
import logging
import shutil
import socket
import time

import httpx
import pytest
from conftest import client, serve_app, sim_args

from appkit import settings, ui
from appkit.server.cache import cache_bytes
from appkit.server.connections import HeaderDeadline

pytestmark = pytest.mark.slow  # a live server under attack

ROOM = 4 * 2**20  # the cache's room for uploads in this server, over what it holds at its start
PART = 2**20  # one file of the many in one upload


@pytest.fixture(scope="module")
def app(shipped_dir, free_port, tmp_path_factory):
    import gradio.utils

    models = tmp_path_factory.mktemp("round-two-models")
    for path in shipped_dir.glob("*.pt"):
        shutil.copyfile(path, models / path.name)
    folder = gradio.utils.get_upload_folder()
    cap = cache_bytes(folder) + ROOM
    doors = ui.middleware(max_bytes=cap, folder=folder, check_every_s=0)
    with serve_app(models, free_port, app_kwargs={"middleware": doors}) as url:
        yield url, folder, cap


def fn_indices(url) -> dict[str, int]:
    return {d["api_name"]: i for i, d in enumerate(httpx.get(url + "config").json()["dependencies"])
            if d.get("api_name")}


def test_one_upload_of_many_files_is_cut_off_at_the_caches_cap(app):
    url, folder, cap = app
    files = [("files", (f"part{i}.bin", b"x" * PART)) for i in range(3 * ROOM // PART)]  # three times the room
    refused = httpx.post(url + "gradio_api/upload", files=files, timeout=60)
    assert refused.status_code == 507 and "room for uploads" in refused.text
    assert cache_bytes(folder) <= cap + PART  # within its cap plus one file (it held 1,007 MiB of a 60 MiB cap)
    good = httpx.post(url + "gradio_api/upload", files={"files": ("model.pt", b"y" * 1000)}, timeout=30)
    assert good.status_code == 200 and good.json()[0].endswith("model.pt")  # the room came back


@pytest.mark.parametrize("fn_index, session_hash", [(999, "odd-page"), (-1, "odd-page"), ("simulate", "odd-page"),
                                                    ("<simulate>", ""), ("<simulate>", None), ("<simulate>", "a/b")])
def test_a_join_naming_no_event_or_no_page_is_refused_with_400_and_the_next_served(app, fn_index, session_hash):
    # Gradio answered 500 with a logged traceback
    url, _, _ = app
    if isinstance(fn_index, str) and fn_index.startswith("<"):
        fn_index = fn_indices(url)[fn_index[1:-1]]
    refused = httpx.post(url + "gradio_api/queue/join", json={"data": [], "fn_index": fn_index,
                                                             "session_hash": session_hash}, timeout=10)
    assert refused.status_code in (400, 422), (refused.status_code, refused.text)
    assert "Traceback" not in refused.text
    result = client(url).predict(**sim_args(robots=2, steps=10, fps=30), api_name="/simulate")
    assert "2 robots on classic" in result[2]  # a good request is served after it


def test_a_join_carrying_junk_is_refused_before_it_is_held_and_the_next_served(app):
    # 32 queued joins with a 20 MB junk field took the server from 0.79 to 2.12 GB, held after they drained
    url, _, _ = app
    junk = {"data": [], "fn_index": fn_indices(url)["simulate"], "session_hash": "junk-page",
            "junk": "x" * (settings.MAX_REQUEST_BYTES + 1)}
    refused = httpx.post(url + "gradio_api/queue/join", json=junk, timeout=30)
    assert refused.status_code == 413 and "at most" in refused.text
    chunked = httpx.post(url + "gradio_api/queue/join", timeout=30,  # no length said: counted as it arrives
                         content=(b"x" * 65536 for _ in range(settings.MAX_REQUEST_BYTES // 65536 + 2)))
    assert chunked.status_code == 413
    result = client(url).predict(**sim_args(robots=2, steps=10, fps=30), api_name="/simulate")
    assert "2 robots on classic" in result[2]  # a good request is served after them


def test_another_local_origin_may_not_read_the_app_and_no_other_page_may_frame_it(app):
    # any http://localhost:* origin was allowed with credentials, and any page could frame the app
    url, _, _ = app
    foreign = httpx.get(url + "config", headers={"Origin": "http://localhost:9999"}, timeout=10)
    # without Allow-Origin a browser gives the page nothing (Gradio's Allow-Credentials alone lets nothing through)
    assert foreign.status_code == 200 and "access-control-allow-origin" not in foreign.headers
    preflight = httpx.options(url + "gradio_api/queue/join", timeout=10, headers={
        "Origin": "http://localhost:9999", "Access-Control-Request-Method": "POST"})
    assert "access-control-allow-origin" not in preflight.headers
    page = httpx.get(url, timeout=10)
    assert page.headers["content-security-policy"] == "frame-ancestors 'self'"
    assert page.headers["x-frame-options"] == "SAMEORIGIN"
    result = client(url).predict(**sim_args(robots=2, steps=10, fps=30), api_name="/simulate")
    assert "2 robots on classic" in result[2]  # its own clients are served


def test_an_upload_naming_an_empty_path_is_refused_without_naming_the_servers_folders(app):
    # Gradio answered "Cannot move /.../main" (the server's working folder)
    url, _, _ = app
    file = {"path": "", "orig_name": "m.pt", "meta": {"_type": "gradio.FileData"}}
    refused = httpx.post(url + "gradio_api/queue/join", timeout=10, json={
        "data": [file, None], "fn_index": fn_indices(url)["upload_model"], "session_hash": "empty-path-page"})
    assert refused.status_code == 400 and "uploaded to this server first" in refused.text
    assert "/" not in refused.json()["detail"].replace("uploaded to this server", "")
    result = client(url).predict(**sim_args(robots=2, steps=10, fps=30), api_name="/simulate")
    assert "2 robots on classic" in result[2]


def _half_open(url: str, prefix: bytes) -> socket.socket:
    host, port = httpx.URL(url).host, httpx.URL(url).port
    sock = socket.create_connection((host, port), timeout=10)
    sock.sendall(prefix)
    return sock


def _closed_by_the_server(sock: socket.socket, seconds: float, trickle: bool = False) -> bool:
    """Whether the server closes `sock` within `seconds` (sending nothing, or a header byte every 0.2 s)."""
    deadline = time.monotonic() + seconds
    sock.settimeout(0.2)
    try:
        while time.monotonic() < deadline:
            try:
                if sock.recv(1024) == b"":
                    return True
            except TimeoutError:
                if trickle:
                    sock.sendall(b"a")  # a header line that never ends
        return False
    except (ConnectionResetError, BrokenPipeError):
        return True
    finally:
        sock.close()


def test_a_request_whose_headers_never_end_is_closed_and_a_slow_body_is_not(app, monkeypatch):
    # uvicorn has no header timeout: 3,000 sockets sending partial headers were held at least 30 s
    url, _, _ = app
    monkeypatch.setattr(HeaderDeadline, "header_s", 1)
    silent = [_half_open(url, b"GET /config HTTP/1.1\r\nHost: 127.0.0.1\r\n") for _ in range(20)]
    trickling = _half_open(url, b"GET /config HTTP/1.1\r\nX-Slow: ")
    assert _closed_by_the_server(trickling, 30, trickle=True)  # a byte at a time does not move the deadline
    assert all(_closed_by_the_server(sock, 30) for sock in silent)
    # headers sent at once, the body two deadlines later: the app's to bound, and served
    sock = _half_open(url, b"POST /gradio_api/upload HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: multipart/form-data;"
                           b" boundary=b\r\nContent-Length: 81\r\n\r\n")
    time.sleep(2)
    sock.sendall(b'--b\r\nContent-Disposition: form-data; name="files"; filename="a.pt"\r\n\r\nxx\r\n--b--\r\n')
    sock.settimeout(30)
    assert sock.recv(4096).startswith(b"HTTP/1.1 200"), "a slow body is not a slow header"
    sock.close()
    # and a stream longer than the deadline plays to its end
    result = client(url).predict(**sim_args(robots=2, steps=60, fps=30), api_name="/simulate")
    assert "60 / 60" in result[1]


class _Kept(logging.Handler):
    def __init__(self):
        super().__init__()
        self.records = []

    def emit(self, record):
        self.records.append(record)


def test_malformed_requests_get_a_4xx_and_leave_no_traceback_in_the_log(app, capfd):
    # each logged a traceback of 20-80 lines (a client repeating one floods the log); the short join's echoed
    # every value it was sent
    url, _, _ = app
    kept = _Kept()
    logging.getLogger("uvicorn.error").addHandler(kept)
    try:
        stream = httpx.get(url + "gradio_api/queue/data", params={"session_hash": "nobody"}, timeout=30)
        assert stream.status_code == 404 and "No events" in stream.text
        upload = httpx.post(url + "gradio_api/upload", content=b"x" * 100, timeout=30,
                            headers={"Content-Type": "multipart/form-data; boundary=b"})
        assert upload.status_code == 400 and "multipart" in upload.text
        wanted = fn_indices(url)["simulate"]
        short = httpx.post(url + "gradio_api/queue/join", timeout=30, json={
            "data": [["x"], {"a": 1}], "fn_index": wanted, "session_hash": "short-page"})
        assert short.status_code == 400 and "gave 2" in short.text
        time.sleep(1)  # a traceback Gradio logs comes from its queue's task, after the answer
    finally:
        logging.getLogger("uvicorn.error").removeHandler(kept)
    assert not [r for r in kept.records if r.exc_info] and "Traceback" not in capfd.readouterr().err
    result = client(url).predict(**sim_args(robots=2, steps=10, fps=30), api_name="/simulate")
    assert "2 robots on classic" in result[2]
