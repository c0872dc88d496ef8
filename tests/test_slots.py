"""appkit/server/slots.py: the first-come, first-served line for the server's few slots (other tests, through the
app: test_app.py, test_app_faults.py)."""
import threading
import time

import pytest

from appkit.server.slots import Slots


def test_capacity_holders_at_once_the_rest_wait_in_the_order_they_came():
    slots = Slots(2)
    for ticket in "abcd":
        slots.join(ticket)
    assert [slots.try_acquire(t) for t in "abcd"] == [True, True, False, False]
    assert (slots.running, slots.waiting) == (2, 2)
    assert [slots.position(t) for t in "abcd"] == [0, 0, 1, 2]
    slots.release("a")
    assert not slots.try_acquire("d")  # d is second in line: c's slot is not d's to take
    assert slots.try_acquire("c") and slots.position("d") == 1
    slots.release("b")
    assert slots.try_acquire("d") and (slots.running, slots.waiting) == (2, 0)


def test_with_two_free_slots_either_of_the_first_two_may_take_one():
    slots = Slots(3)
    slots.join("x")
    assert slots.try_acquire("x")
    for ticket in "abc":
        slots.join(ticket)
    assert slots.try_acquire("b")  # two slots free: b need not wait for a to come round
    assert not slots.try_acquire("c")  # one free now, and a is before c
    assert slots.try_acquire("a")


def test_a_ticket_not_in_line_takes_no_slot():
    slots = Slots(1)
    assert not slots.try_acquire("stranger") and slots.running == 0


def test_joining_twice_or_while_holding_is_one_place():
    slots = Slots(1)
    slots.join("a")
    slots.join("a")
    assert slots.waiting == 1
    assert slots.try_acquire("a") and slots.try_acquire("a")  # a holder asking again still holds one slot
    slots.join("a")
    assert (slots.running, slots.waiting) == (1, 0) and slots.holds("a")


def test_release_gives_back_a_slot_or_leaves_the_line_and_is_harmless_twice():
    slots = Slots(1)
    for ticket in "abc":
        slots.join(ticket)
    assert slots.try_acquire("a")
    slots.release("b")  # leaves the line
    assert slots.position("c") == 1
    slots.release("a")
    slots.release("a")
    slots.release("nobody")
    assert not slots.holds("a") and slots.running == 0 and slots.try_acquire("c")


@pytest.mark.parametrize("capacity", [0, -1])
def test_a_line_needs_a_slot(capacity):
    with pytest.raises(ValueError, match="capacity must be at least 1"):
        Slots(capacity)


def test_waiting_says_the_place_in_line_and_ends_holding_a_slot():
    slots = Slots(1)
    slots.join("first")
    assert slots.try_acquire("first")
    sleeps = []

    def sleep(seconds):
        sleeps.append(seconds)
        if len(sleeps) == 3:
            slots.release("first")

    places = list(slots.wait_turn("second", stopped=lambda: False, sleep=sleep, every_s=0.0))
    assert places == [1, 1, 1] and sleeps == [0.2] * 3
    assert slots.holds("second") and slots.waiting == 0


def test_a_stopped_wait_ends_without_a_slot_and_still_in_line():
    slots = Slots(1)
    slots.join("first")
    slots.try_acquire("first")
    asked = []
    places = list(slots.wait_turn("second", stopped=lambda: asked.append(1) or len(asked) > 2,
                                  sleep=lambda s: None, every_s=0.0))
    assert places == [1, 1] and not slots.holds("second")
    assert slots.position("second") == 1  # the caller releases it (the app does, in a finally)


def test_a_free_slot_is_taken_at_once_without_a_yield():
    slots = Slots(1)
    assert list(slots.wait_turn("a", stopped=lambda: False, sleep=lambda s: pytest.fail("slept"))) == []
    assert slots.holds("a")


def test_the_place_is_said_about_every_every_s_not_every_poll():
    slots = Slots(1)
    slots.join("first")
    slots.try_acquire("first")
    polls = []

    def sleep(seconds):
        polls.append(seconds)
        if len(polls) == 20:
            slots.release("first")

    places = list(slots.wait_turn("second", stopped=lambda: False, sleep=sleep, every_s=3600.0))
    assert places == [1] and len(polls) == 20  # once at the start; the hour never passed


def test_many_threads_never_hold_more_than_the_capacity():
    slots, held, most, lock = Slots(3), [0], [0], threading.Lock()

    def worker(name):
        for _ in slots.wait_turn(name, stopped=lambda: False, sleep=lambda s: None, every_s=10.0):
            pass
        with lock:
            held[0] += 1
            most[0] = max(most[0], held[0], slots.running)
        time.sleep(0.002)  # hold it a while, so holders overlap
        with lock:
            held[0] -= 1
        slots.release(name)

    threads = [threading.Thread(target=worker, args=(f"t{i}",)) for i in range(24)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=10)
    assert not any(t.is_alive() for t in threads)
    assert 1 < most[0] <= 3 and slots.running == 0 and slots.waiting == 0
