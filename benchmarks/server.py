"""A live app server for the benchmarks that measure one: `python app.py` on a free 127.0.0.1 port, in a temp
folder of its own (its cache, sessions and log), with its resident memory read from /proc.

    with Server() as server:        # returns once the page answers 200
        time.sleep(WARM_UP_S)       # torch and the models load after it starts serving
        server.rss_mb()
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WARM_UP_S = 10  # a fresh server's warm-up (torch, models) is not counted in any figure


def load_average() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


class Server:
    """`python app.py` on a free loopback port, in a temp folder of its own."""

    def __init__(self, root: Path = ROOT, **env):
        import socket

        self.root = root  # the tree whose app.py runs (a worktree of an older commit, to measure "before")
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.folder = Path(tempfile.mkdtemp(prefix="hardening-"))
        self.url = f"http://127.0.0.1:{self.port}/"
        self.env = {**os.environ, "TMPDIR": str(self.folder), "GRADIO_SERVER_PORT": str(self.port),
                    "GRADIO_TEMP_DIR": str(self.folder / "gradio"), "GRADIO_ANALYTICS_ENABLED": "False",
                    "HF_HUB_OFFLINE": "1", "WAREHOUSE_TRAIN_THREADS": "1", **env}

    def __enter__(self):
        import httpx

        self.log = open(self.folder / "server.log", "w")  # the server's stderr; closed on exit
        self.process = subprocess.Popen([sys.executable, "app.py"], cwd=self.root, env=self.env,
                                        stdout=subprocess.DEVNULL, stderr=self.log)
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                if httpx.get(self.url, timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                time.sleep(0.3)
        raise SystemExit(f"the app did not start: {(self.folder / 'server.log').read_text()[-2000:]}")

    def __exit__(self, *exc):
        self.process.terminate()
        self.process.wait(timeout=60)
        self.log.close()
        shutil.rmtree(self.folder, ignore_errors=True)

    def _status_mb(self, field: str) -> float:
        for line in Path(f"/proc/{self.process.pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
        return float("nan")

    def rss_mb(self) -> float:
        return self._status_mb("VmRSS")

    def peak_mb(self) -> float:
        """The most memory the server held since start or since forget_peak (VmHWM)."""
        return self._status_mb("VmHWM")

    def forget_peak(self) -> None:
        """Start a new peak from now (Linux: 5 into clear_refs resets VmHWM)."""
        Path(f"/proc/{self.process.pid}/clear_refs").write_text("5")

    def log_text(self) -> str:
        self.log.flush()
        return (self.folder / "server.log").read_text(errors="replace")

    def disk_mb(self) -> float:
        return sum(p.stat().st_size for p in self.folder.rglob("*") if p.is_file()) / 2**20

    def fn_index(self, api_name: str) -> int:
        import httpx

        deps = httpx.get(self.url + "config", timeout=10).json()["dependencies"]
        return next(i for i, d in enumerate(deps) if d.get("api_name") == api_name)

    def join(self, fn_index: int, data: list, session_hash: str) -> int:
        import httpx

        return httpx.post(self.url + "gradio_api/queue/join", timeout=30,
                          json={"data": data, "fn_index": fn_index, "session_hash": session_hash}).status_code
