"""`python app.py` as a process (issue 15): a stale session folder of a dead server is cleared at start,
and SIGTERM (what docker, systemd and Spaces send) ends it as Ctrl-C does, its sessions' files removed."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import client, tiny_checkpoint, train_args, wait_until_served

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def dead_pid() -> int:
    child = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(child.stdout)


def test_sigterm_removes_the_sessions_files_and_a_dead_servers_folder_goes_at_start(tmp_path, free_port):
    sessions = tmp_path / f"warehouse-sessions-{os.getuid()}"
    stale = sessions / str(dead_pid()) / "left-by-a-killed-server"
    stale.mkdir(parents=True)
    (stale / "model.pt").write_bytes(b"x")
    env = {**os.environ, "TMPDIR": str(tmp_path), "GRADIO_SERVER_PORT": str(free_port),
           "GRADIO_TEMP_DIR": str(tmp_path / "gradio"), "GRADIO_ANALYTICS_ENABLED": "False", "HF_HUB_OFFLINE": "1"}
    server = subprocess.Popen([sys.executable, "app.py"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                              stderr=open(tmp_path / "server.log", "w"))
    try:
        url = f"http://127.0.0.1:{free_port}/"
        wait_until_served(url, server, tmp_path / "server.log")
        assert not stale.exists()  # cleared before serving
        from gradio_client import handle_file
        status = client(url).predict(handle_file(str(tiny_checkpoint(tmp_path / "m.pt"))),
                                                    api_name="/upload_model")[0]
        assert "Uploaded" in status
        live = sessions / str(server.pid)
        assert any(live.rglob("uploaded-*.pt"))  # the session's copy of the upload
        # a training that runs at the signal saves its model as it stops: that file went after the folders did
        training = client(url).submit(**train_args(budget=300, budget_kind="seconds"), api_name="/train")
        deadline = time.monotonic() + 120
        while len(training.outputs()) < 3 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(training.outputs()) >= 3, "the training did not start"
        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=60) == 0
        assert not any(live.rglob("*.pt")), list(live.rglob("*"))
    finally:
        if server.poll() is None:
            server.kill()


def test_a_second_sigterm_does_not_break_the_shutdown(tmp_path, free_port):
    env = {**os.environ, "TMPDIR": str(tmp_path), "GRADIO_SERVER_PORT": str(free_port),
           "GRADIO_TEMP_DIR": str(tmp_path / "gradio"), "GRADIO_ANALYTICS_ENABLED": "False", "HF_HUB_OFFLINE": "1"}
    log = tmp_path / "server.log"
    server = subprocess.Popen([sys.executable, "app.py"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                              stderr=open(log, "w"))
    try:
        wait_until_served(f"http://127.0.0.1:{free_port}/", server, log)
        server.send_signal(signal.SIGTERM)
        server.send_signal(signal.SIGTERM)  # e.g. `timeout` or a process-group kill passes it on again
        assert server.wait(timeout=30) == 0
        assert "Traceback" not in log.read_text()
    finally:
        if server.poll() is None:
            server.kill()
