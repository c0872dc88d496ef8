"""Sweep Gradio's file cache: streamed frames, GIFs, downloads and uploads older than a set age are removed.

Every streamed frame is a PNG file in Gradio's cache. Gradio's own sweep (`delete_cache` on gr.Blocks)
misses most of them: once a session updates an output (a gr.skip() counts), Gradio records that output's
later files on a per-session copy of the component, which its sweep never visits (Gradio 6.33), so a
busy server's cache only grows. This sweep walks the cache folder itself and spares only the files
the page itself shows (the components' initial values). `python app.py` gives the app a cache folder
of its own, so no other app's files are ever touched.
"""
from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path

log = logging.getLogger(__name__)


def kept_files(demo) -> set[str]:
    """Paths the page needs for as long as the server runs: the components' initial files."""
    kept = set()
    for block in demo.blocks.values():
        kept.update(str(Path(p).resolve()) for p in getattr(block, "keep_in_cache", ()))
    return kept


def sweep(folder: Path, max_age_s: float, kept: set[str], now: float | None = None) -> int:
    """Remove files under `folder` not modified for `max_age_s` seconds (except `kept`), then empty folders;
    returns how many files went."""
    now = time.time() if now is None else now
    removed = 0
    for root, dirs, files in os.walk(folder, topdown=False):
        emptied = False
        for name in files:
            path = Path(root) / name
            try:
                if str(path.resolve()) in kept or now - path.lstat().st_mtime <= max_age_s:
                    continue
                path.unlink()
                removed += 1
                emptied = True
            except OSError:  # gone already, or being replaced: the next sweep sees it
                continue
        if Path(root) != Path(folder):
            try:
                # A young empty folder is one Gradio has just made for a file it is about to write
                # (removing it failed a streamed frame with FileNotFoundError): only folders this
                # sweep emptied, or old ones, go.
                if emptied or now - os.lstat(root).st_mtime > max_age_s:
                    os.rmdir(root)  # only succeeds when empty
            except OSError:
                pass
    return removed


def sweep_in_background(demo, every_s: float, max_age_s: float) -> threading.Thread:
    """Sweep the app's Gradio cache every `every_s` seconds, for as long as the process runs."""
    folder = Path(demo.GRADIO_CACHE)

    def loop():
        while True:
            time.sleep(every_s)
            try:
                removed = sweep(folder, max_age_s, kept_files(demo))
                if removed:
                    log.info("cache sweep: removed %d files older than %s s from %s", removed, max_age_s, folder)
            except Exception:  # noqa: BLE001  (a sweep that fails must not stop the next one)
                log.exception("cache sweep failed")

    thread = threading.Thread(target=loop, name="cache-sweep", daemon=True)
    thread.start()
    return thread
