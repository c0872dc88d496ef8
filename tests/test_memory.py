"""appkit/server/memory.py: freed memory handed back to the operating system once a run is over (other tests, of the
server's resident memory over many runs: test_load.py, benchmarks/app_memory.py)."""
import platform
import threading

import pytest

from appkit.server import memory


class FakeLibc:
    def __init__(self):
        self.trims = []

    def malloc_trim(self, pad):
        self.trims.append((pad, threading.current_thread().name))
        return 1


@pytest.fixture
def libc(monkeypatch):
    fake = FakeLibc()
    monkeypatch.setattr(memory, "_LIBC", fake)
    return fake


def test_give_back_collects_garbage_then_trims_every_arena(libc, monkeypatch):
    order = []
    monkeypatch.setattr(memory.gc, "collect", lambda: order.append("collect"))
    libc.malloc_trim = lambda pad: order.append(("trim", pad))
    assert memory.give_back() is True
    assert order == ["collect", ("trim", 0)]  # pad 0: release every free page, keep no slack


def test_give_back_without_collecting_only_trims(libc, monkeypatch):
    monkeypatch.setattr(memory.gc, "collect", lambda: pytest.fail("collected"))
    assert memory.give_back(collect=False) is True and len(libc.trims) == 1


@pytest.mark.parametrize("found", [False, object()])  # no C library found; one without malloc_trim (not glibc)
def test_without_malloc_trim_give_back_is_a_no_op_that_says_so(monkeypatch, found):
    monkeypatch.setattr(memory, "_LIBC", found)
    assert memory.give_back(collect=False) is False


def test_trim_soon_trims_on_a_thread_of_its_own_without_collecting(libc, monkeypatch):
    monkeypatch.setattr(memory.gc, "collect", lambda: pytest.fail("a collection would hold the GIL"))
    before = {t.ident for t in threading.enumerate()}
    memory.trim_soon()
    for thread in threading.enumerate():
        if thread.name == "trim" and thread.ident not in before:
            assert thread.daemon
            thread.join(timeout=5)
    assert libc.trims == [(0, "trim")]


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_on_glibc_the_real_heap_is_trimmed(monkeypatch):
    monkeypatch.setattr(memory, "_LIBC", None)  # found afresh
    assert memory.give_back(collect=False) is True
    assert memory._LIBC and hasattr(memory._LIBC, "malloc_trim")
