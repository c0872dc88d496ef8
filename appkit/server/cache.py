"""Sweep Gradio's file cache: streamed frames, GIFs, downloads and uploads older than a set age are removed.

Every streamed frame is a PNG file in Gradio's cache. Gradio's own sweep (`delete_cache` on gr.Blocks)
misses most of them: once a session updates an output (a gr.skip() counts), Gradio records that output's
later files on a per-session copy of the component, which its sweep never visits (Gradio 6.33), so a
busy server's cache only grows. This sweep walks the cache folder itself and spares only the files
the page itself shows (the components' initial values). It visits only the folders Gradio makes
(named by a file's sha256), so nothing else in the folder is touched even when it is a shared TMPDIR,
and it keeps the cache under a byte cap, oldest files first; uploads are counted against that cap byte by byte
as they arrive (50 uploads of 8 MB once landed in 4 s with no session at all). `python app.py` gives the app a
cache folder of its own.
"""
from __future__ import annotations

import logging
import os
import re
import threading
import time
from pathlib import Path

from starlette.responses import PlainTextResponse

log = logging.getLogger(__name__)
GRADIO_FOLDER = re.compile(r"[0-9a-f]{64}")  # processing_utils names each cached file's folder by its sha256
GRACE_S = 60  # a file this young may be on its way to a browser: even a full cache keeps it
LANDING_S = 2.0  # an upload that ended this long ago is in the cache's measurement (see UploadRoom._measure_if_due)
_WAKE = threading.Event()  # set when an upload finds the cache full: the background sweep runs at once


def kept_files(demo) -> set[str]:
    """Paths the page needs for as long as the server runs: the components' initial files."""
    kept = set()
    for block in demo.blocks.values():
        kept.update(str(Path(p).resolve()) for p in getattr(block, "keep_in_cache", ()))
    return kept


def held_copies(folder: Path, originals) -> set[str]:
    """Gradio's cached copies (same name and size) of files a live session still offers (its model for
    the Download button, its GIF): the link must work for as long as the session holds the file."""
    wanted = set()
    for path in originals:
        try:
            wanted.add((Path(path).name, os.stat(path).st_size))
        except OSError:
            continue
    return {p for p, _, size in _cached_files(folder) if (Path(p).name, size) in wanted}


def sweep(folder: Path, max_age_s: float, kept: set[str], now: float | None = None,
          max_bytes: int | None = None) -> int:
    """Remove files in Gradio's folders under `folder` not modified for `max_age_s` seconds (GRACE_S at least;
    except `kept`),
    then the oldest others while they add up to more than `max_bytes`, then folders empty for GRACE_S;
    returns how many files went."""
    now = time.time() if now is None else now
    # a file under GRACE_S may be on its way to a browser, whatever the age asked: with a 1 s age, 13 of 16 short
    # simulations lost their last frame (403) before the page fetched it
    max_age_s = max(max_age_s, GRACE_S)
    files = [f for f in _cached_files(folder) if f[0] not in kept]
    young = [f for f in files if now - f[1] <= max_age_s]  # (the byte cap spares those under GRACE_S too)
    removed = sum(_remove(path) for path, mtime, _ in files if now - mtime > max_age_s)
    if max_bytes is not None:
        total = sum(size for _, _, size in young)
        for path, mtime, size in sorted(young, key=lambda f: f[1]):
            if total <= max_bytes or now - mtime < GRACE_S:
                break
            removed += _remove(path)
            total -= size
    _remove_empty_folders(folder, now)
    return removed


def cache_bytes(folder: Path) -> int:
    """Bytes in Gradio's folders under `folder`."""
    return sum(size for _, _, size in _cached_files(folder))


def _cached_files(folder: Path) -> list[tuple[str, float, int]]:
    """(resolved path, mtime, size) of every file in Gradio's hash-named folders under `folder`."""
    found = []
    try:
        tops = [entry for entry in os.scandir(folder) if entry.is_dir(follow_symlinks=False)
                and GRADIO_FOLDER.fullmatch(entry.name)]
    except OSError:
        return found
    for top in tops:
        for root, _, names in os.walk(top.path):
            for name in names:
                path = os.path.join(root, name)
                try:
                    stat = os.lstat(path)
                except OSError:  # gone already
                    continue
                found.append((str(Path(path).resolve()), stat.st_mtime, stat.st_size))
    return found


def _remove(path: str) -> int:
    try:
        os.unlink(path)
        return 1
    except OSError:  # gone already, or being replaced: the next sweep sees it
        return 0


def _remove_empty_folders(folder: Path, now: float) -> None:
    for entry in list(os.scandir(folder)):
        if not (entry.is_dir(follow_symlinks=False) and GRADIO_FOLDER.fullmatch(entry.name)):
            continue
        for root, _, _ in os.walk(entry.path, topdown=False):
            try:
                # Gradio makes a file's folder (or finds it there: the same picture again names the same
                # folder), then writes the file into it; a folder removed in between fails that write with
                # FileNotFoundError (a streamed frame, or a training chart's picture under load). A folder's
                # time changes when a file in it is made or removed, so one untouched for GRACE_S has been
                # empty that long: only those go, never one this sweep has just emptied.
                if now - os.lstat(root).st_mtime > GRACE_S:
                    os.rmdir(root)  # only succeeds when empty
            except OSError:
                pass


class UploadRoom:
    """ASGI middleware: the uploads' bytes keep Gradio's cache within `max_bytes`, counted as they arrive.

    An upload is refused at once while the cache is over its cap, and cut off once the bytes it has sent, with
    those of the other uploads in flight and of the uploads that landed since the cache was last measured, would
    pass it: checked once a request, one POST of 125 files of 8 MB took a 60 MiB cache to 1,007 MiB. Gradio's
    multipart parser removes the files of an upload cut off (the error it is given is its own)."""

    def __init__(self, app, max_bytes: int, folder=None, check_every_s: float = 1.0):
        self.app, self.max_bytes, self.check_every_s = app, max_bytes, check_every_s
        self.folder = folder
        self._checked, self._measured = -float("inf"), 0
        self._in_flight = 0  # bytes of the uploads arriving now
        self._landed: list[tuple[float, int]] = []  # (when, bytes) of uploads ended lately: maybe not measured yet
        self._lock = threading.Lock()

    async def __call__(self, scope, receive, send):
        if not (scope["type"] == "http" and scope.get("method") == "POST"
                and scope.get("path", "").endswith("/gradio_api/upload")):
            await self.app(scope, receive, send)
            return
        if self.full():
            await PlainTextResponse(self._refusal(), status_code=507)(scope, receive, send)
            return
        mine, cut = 0, False

        async def counted_receive():
            nonlocal mine, cut
            message = await receive()
            size = len(message.get("body", b"")) if message.get("type") == "http.request" else 0
            if size and not self._take(size):
                cut = True
                from gradio.route_utils import MultiPartException  # its parser then removes the upload's files

                raise MultiPartException(self._refusal())
            mine += size
            return message

        async def told_send(message):
            if cut and message.get("type") == "http.response.start":
                message = {**message, "status": 507}  # Gradio answers its parser's errors with 400
            await send(message)

        try:
            await self.app(scope, counted_receive, told_send)
        finally:
            with self._lock:
                self._in_flight -= mine
                if not cut:
                    self._landed.append((time.monotonic(), mine))

    def _refusal(self) -> str:
        return f"The server's room for uploads ({self.max_bytes // 2**20} MB) is full; try again in a few minutes."

    def _take(self, size: int) -> bool:
        """Count `size` more bytes in flight if the cache has room for them (else the sweep is woken)."""
        with self._lock:
            self._measure_if_due()
            if self._measured + self._landed_bytes() + self._in_flight + size > self.max_bytes:
                _WAKE.set()
                return False
            self._in_flight += size
            return True

    def full(self) -> bool:
        """Whether the cache is over its cap (measured at most once a `check_every_s`); if so the sweep is woken."""
        with self._lock:
            self._measure_if_due()
            full = self._measured + self._landed_bytes() > self.max_bytes
            if full:
                _WAKE.set()
            return full

    def _measure_if_due(self) -> None:
        if time.monotonic() - self._checked >= self.check_every_s:
            from gradio.utils import get_upload_folder  # read at call time: tests point it elsewhere

            now = time.monotonic()
            self._measured = cache_bytes(Path(self.folder or get_upload_folder()))
            # Gradio moves an upload's files into the cache just after answering: one that ended a moment ago may
            # not be in this measurement yet, so it is counted on (twice at worst) for LANDING_S
            self._landed = [(when, size) for when, size in self._landed if now - when < LANDING_S]
            self._checked = now

    def _landed_bytes(self) -> int:
        return sum(size for _, size in self._landed)


def sweep_in_background(demo, every_s: float, max_age_s: float, max_bytes: int | None = None) -> threading.Thread:
    """Sweep the app's Gradio cache every `every_s` seconds, for as long as the process runs."""
    folder = Path(demo.GRADIO_CACHE)

    def loop():
        while True:
            _WAKE.wait(every_s)
            _WAKE.clear()
            try:
                from appkit.server.session import STORE

                kept = kept_files(demo) | held_copies(folder, STORE.offered_files())
                removed = sweep(folder, max_age_s, kept, max_bytes=max_bytes)
                if removed:
                    log.info("cache sweep: removed %d files older than %s s from %s", removed, max_age_s, folder)
            except Exception:  # noqa: BLE001  (a sweep that fails must not stop the next one)
                log.exception("cache sweep failed")

    thread = threading.Thread(target=loop, name="cache-sweep", daemon=True)
    thread.start()
    return thread
