"""The HIL link's stream I/O (atdm_sitl.mavlink.stream_io) on real TCP sockets on loopback: BusyWait's
poll-then-sleep policy and deadlines, end of stream, and send_all's all-or-nothing contract."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from atdm_sitl.mavlink.stream_io import BusyWait, send_all


@pytest.fixture
def pair():
    """A connected TCP pair on 127.0.0.1: (ours, non-blocking; theirs, blocking)."""
    listener = socket.create_server(("127.0.0.1", 0))
    theirs = socket.create_connection(listener.getsockname(), timeout=5.0)
    ours, _ = listener.accept()
    listener.close()
    ours.setblocking(False)
    yield ours, theirs
    ours.close()
    theirs.close()


class StepClock:
    """A clock that advances ``step_s`` per reading: the poll budget runs out after a known number
    of polls, whatever the machine's speed."""

    def __init__(self, step_s: float) -> None:
        self.now, self.step_s = 0.0, step_s

    def __call__(self) -> float:
        self.now += self.step_s
        return self.now


def test_bytes_already_there_come_back_without_waiting(pair):
    ours, theirs = pair
    theirs.sendall(b"hello")
    time.sleep(0.05)
    clock = StepClock(1.0)  # any wait would use it
    assert BusyWait(0.001, clock).receive(ours, 5.0) == b"hello"
    assert clock.now == 0.0


def test_bytes_that_arrive_while_polling_keep_it_polling(pair):
    ours, theirs = pair
    wait = BusyWait(30.0)  # a budget far longer than the sender's delay
    timer = threading.Timer(0.05, theirs.sendall, args=(b"reply",))
    timer.start()
    t0 = time.thread_time()
    assert wait.receive(ours, 5.0) == b"reply"
    timer.join()
    assert wait.polling
    assert time.thread_time() - t0 > 0.02  # it spent the wait on the CPU (polling), not asleep


def test_two_waits_longer_than_the_budget_sleep_and_the_next_one_starts_asleep(pair):
    ours, theirs = pair
    clock = StepClock(0.0005)
    wait = BusyWait(0.001, clock)  # the budget is spent after two polls
    for late in (b"late", b"later"):
        assert wait.polling  # one long wait is a hiccup: the next one still polls first
        timer = threading.Timer(0.2, theirs.sendall, args=(late,))
        timer.start()
        assert wait.receive(ours, 5.0) == late
        timer.join()
    assert not wait.polling  # e.g. a paced run: the next wait sleeps at once
    theirs.sendall(b"prompt")
    time.sleep(0.05)
    assert wait.receive(ours, 5.0) == b"prompt"  # read at once: still not polling...
    assert not wait.polling
    clock.step_s = 0.0  # ...and a sleep shorter than the budget (by this clock) turns polling on
    timer = threading.Timer(0.05, theirs.sendall, args=(b"quick",))
    timer.start()
    assert wait.receive(ours, 5.0) == b"quick"
    timer.join()
    assert wait.polling


def test_nothing_within_the_timeout_is_empty_bytes_and_the_deadline_holds(pair):
    ours, _ = pair
    for budget in (0.0, 0.01, 10.0):  # a budget longer than the timeout polls only until the timeout
        wait = BusyWait(budget)
        t0 = time.monotonic()
        assert wait.receive(ours, 0.1) == b""
        assert 0.09 <= time.monotonic() - t0 < 2.0


def test_end_of_stream_is_none(pair):
    ours, theirs = pair
    theirs.close()
    assert BusyWait(0.001).receive(ours, 1.0) is None
    assert BusyWait(0.0).receive(ours, 1.0) is None


def test_zero_budget_never_polls_and_a_negative_one_is_refused():
    assert not BusyWait(0.0).polling
    assert BusyWait(0.001).polling
    with pytest.raises(ValueError, match=">= 0"):
        BusyWait(-1e-6)
    with pytest.raises(ValueError):
        BusyWait(float("nan"))


def test_send_all_writes_everything_even_past_the_socket_buffer(pair):
    ours, theirs = pair
    data = bytes(range(256)) * 40_000  # 10 MB: many times the loopback send buffer
    got = bytearray()

    def drain():
        while len(got) < len(data):
            got.extend(theirs.recv(1 << 20))

    reader = threading.Thread(target=drain)
    reader.start()
    assert send_all(ours, data, 5.0) == len(data)
    reader.join(10.0)
    assert bytes(got) == data


def test_send_all_gives_up_when_the_peer_stops_reading(pair):
    ours, _ = pair  # nobody reads the other end
    t0 = time.monotonic()
    assert send_all(ours, b"\0" * 100_000_000, 0.2) is None
    assert time.monotonic() - t0 < 5.0


def test_send_all_on_a_closed_peer_fails_cleanly(pair):
    ours, theirs = pair
    theirs.close()
    time.sleep(0.05)
    results = [send_all(ours, b"x" * 100_000, 0.5) for _ in range(5)]  # the first may still be buffered
    assert None in results
