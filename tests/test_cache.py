"""appkit/server/cache.py: the sweep of Gradio's file cache (old files out, a byte cap oldest first, only Gradio's own
folders touched) and the upload door that closes while the cache is full (other tests, through the live app:
test_app_attacks.py, test_app_client.py)."""
import asyncio
import os
from pathlib import Path
from types import SimpleNamespace

import gradio.utils  # noqa: F401  (UploadRoom.full imports it: paid here, at collection, not in a test)
import pytest

from appkit.server import cache
from appkit.server.cache import GRACE_S, UploadRoom, cache_bytes, held_copies, kept_files, sweep

NOW = 1_000_000.0


def put(folder: Path, name: str, size: int, age_s: float, digest: str = "a") -> Path:
    """A file of `size` bytes last written `age_s` before NOW, in a Gradio-style folder (64 hex digits)."""
    path = folder / (digest * 64) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x" * size)
    os.utime(path, (NOW - age_s, NOW - age_s))
    return path.resolve()


def test_files_older_than_the_age_go_and_younger_ones_stay(tmp_path):
    old, young = put(tmp_path, "old.png", 10, 600), put(tmp_path, "young.png", 10, 30, digest="b")
    assert sweep(tmp_path, max_age_s=300, kept=set(), now=NOW) == 1
    assert not old.exists() and young.exists()
    # the folder it emptied stays while Gradio may be writing the same picture into it again, then goes
    assert old.parent.is_dir()
    os.utime(old.parent, (NOW - GRACE_S - 1, NOW - GRACE_S - 1))
    assert sweep(tmp_path, max_age_s=300, kept=set(), now=NOW) == 0 and not old.parent.exists()
    assert young.parent.is_dir()


def test_an_age_shorter_than_the_grace_spares_files_on_their_way_to_a_browser(tmp_path):
    # with a 1 s age, 13 of 16 short simulations lost their last frame (403) before the page fetched it
    fresh, old = put(tmp_path, "frame.png", 10, GRACE_S - 5), put(tmp_path, "old.png", 10, GRACE_S + 5, digest="b")
    assert sweep(tmp_path, max_age_s=1, kept=set(), now=NOW) == 1
    assert fresh.exists() and not old.exists()


def test_kept_files_stay_however_old(tmp_path):
    page = put(tmp_path, "logo.png", 10, 10_000)
    assert sweep(tmp_path, 300, kept={str(page)}, now=NOW) == 0 and page.exists()


def test_only_gradios_hash_named_folders_are_touched(tmp_path):
    mine = tmp_path / "not-gradio" / "old.txt"
    mine.parent.mkdir()
    mine.write_text("keep")
    os.utime(mine, (NOW - 10_000, NOW - 10_000))
    loose = tmp_path / "loose.txt"
    loose.write_text("keep")
    os.utime(loose, (NOW - 10_000, NOW - 10_000))
    short = tmp_path / ("a" * 63)  # one digit short of a sha256
    short.mkdir()
    (short / "f").write_text("keep")
    os.utime(short / "f", (NOW - 10_000, NOW - 10_000))
    assert sweep(tmp_path, 300, set(), now=NOW, max_bytes=0) == 0
    assert mine.exists() and loose.exists() and (short / "f").exists()
    assert cache_bytes(tmp_path) == 0  # and the cache's size counts none of them


def test_over_the_byte_cap_the_oldest_go_first_until_it_fits(tmp_path):
    files = [put(tmp_path, f"f{age}.png", 100, age, digest=d) for age, d in ((200, "a"), (150, "b"), (100, "c"),
                                                                            (70, "d"))]
    assert cache_bytes(tmp_path) == 400
    assert sweep(tmp_path, max_age_s=300, kept=set(), now=NOW, max_bytes=250) == 2
    assert [f.exists() for f in files] == [False, False, True, True]
    assert cache_bytes(tmp_path) == 200


def test_the_byte_cap_spares_files_younger_than_the_grace(tmp_path):
    old = put(tmp_path, "old.png", 100, GRACE_S + 5)
    fresh = [put(tmp_path, f"new{i}.png", 100, GRACE_S / 2, digest=d) for i, d in enumerate("bc")]
    assert sweep(tmp_path, max_age_s=3600, kept=set(), now=NOW, max_bytes=0) == 1
    assert not old.exists() and all(f.exists() for f in fresh)  # on its way to a browser: kept over the cap


def test_the_byte_cap_does_not_count_kept_files(tmp_path):
    page = put(tmp_path, "page.png", 1000, 500)
    other = put(tmp_path, "other.png", 100, 500, digest="b")
    assert sweep(tmp_path, max_age_s=3600, kept={str(page)}, now=NOW, max_bytes=150) == 0
    assert page.exists() and other.exists()


def test_a_young_empty_folder_stays_an_old_one_goes(tmp_path):
    young, old = tmp_path / ("c" * 64), tmp_path / ("d" * 64)
    young.mkdir()
    old.mkdir()
    os.utime(old, (NOW - 1000, NOW - 1000))
    os.utime(young, (NOW - 5, NOW - 5))
    sweep(tmp_path, 300, set(), now=NOW)
    assert young.exists() and not old.exists()  # Gradio may be about to write into the young one


def test_held_copies_are_cached_files_of_the_same_name_and_size(tmp_path):
    cache_dir, session_dir = tmp_path / "cache", tmp_path / "session"
    session_dir.mkdir()
    model = session_dir / "model.pt"
    model.write_bytes(b"w" * 50)
    copy = put(cache_dir, "model.pt", 50, 10)
    other_size = put(cache_dir, "model.pt", 49, 10, digest="b")
    other_name = put(cache_dir, "gif.gif", 50, 10, digest="c")
    gone = session_dir / "gone.pt"  # offered once, deleted since: skipped
    assert held_copies(cache_dir, [model, gone]) == {str(copy)}
    assert str(other_size) not in held_copies(cache_dir, [model]) and other_name.exists()


def test_kept_files_are_the_blocks_initial_files(tmp_path):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    demo = SimpleNamespace(blocks={1: SimpleNamespace(keep_in_cache={str(a)}), 2: SimpleNamespace(),
                                   3: SimpleNamespace(keep_in_cache=[str(b)])})
    assert kept_files(demo) == {str(a.resolve()), str(b.resolve())}


def test_a_missing_cache_folder_is_an_empty_one(tmp_path):
    assert cache_bytes(tmp_path / "nowhere") == 0


def call(room, method="POST", path="/gradio_api/upload"):
    sent, passed = [], []

    async def app(scope, receive, send):
        passed.append(scope["path"])

    room.app = app

    async def receive():
        return {"type": "http.request", "body": b""}

    async def send(message):
        sent.append(message)

    asyncio.run(room({"type": "http", "method": method, "path": path, "headers": []}, receive, send))
    return sent, passed


def test_an_upload_is_refused_with_507_while_the_cache_is_over_its_cap(tmp_path, monkeypatch):
    monkeypatch.setattr(cache, "_WAKE", type(cache._WAKE)())
    put(tmp_path, "big.bin", 3 * 2**20, 10)
    room = UploadRoom(None, max_bytes=2 * 2**20, folder=tmp_path)
    sent, passed = call(room)
    assert sent[0]["status"] == 507 and not passed
    assert b"(2 MB) is full" in sent[1]["body"]
    assert cache._WAKE.is_set()  # the sweep is woken at once
    _, passed = call(room, method="GET", path="/gradio_api/upload")
    assert passed  # only uploads are refused
    _, passed = call(room, path="/gradio_api/queue/join")
    assert passed


def test_an_upload_passes_under_the_cap_and_the_cache_is_looked_at_once_a_period(tmp_path, monkeypatch):
    monkeypatch.setattr(cache, "_WAKE", type(cache._WAKE)())
    room = UploadRoom(None, max_bytes=2**20, folder=tmp_path, check_every_s=3600)
    sent, passed = call(room)
    assert passed and not sent
    put(tmp_path, "big.bin", 2 * 2**20, 10)  # full now, but the last look was under a period ago
    assert room.full() is False
    room.check_every_s = 0
    assert room.full() is True and cache._WAKE.is_set()


@pytest.mark.parametrize("cap, size, full", [(100, 100, False), (100, 101, True)])
def test_full_means_over_the_cap_not_at_it(tmp_path, cap, size, full):
    put(tmp_path, "f", size, 10)
    assert UploadRoom(None, max_bytes=cap, folder=tmp_path).full() is full
