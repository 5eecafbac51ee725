"""hil.host.pollwait: the poll-then-block wait of the lockstep round trip."""

import socket
import threading
import time

from hil.host.pollwait import wait_readable


def _pair():
    a, b = socket.socketpair()
    return a, b


def test_data_already_there_is_seen_at_once():
    a, b = _pair()
    try:
        b.send(b"x")
        assert wait_readable(a.fileno(), 1.0, spin_s=1e-3)
    finally:
        a.close(), b.close()


def test_nothing_arrives_returns_false_after_the_whole_timeout():
    a, b = _pair()
    try:
        t0 = time.perf_counter()
        assert not wait_readable(a.fileno(), 0.02, spin_s=5e-3)
        assert time.perf_counter() - t0 >= 0.02 - 1e-3   # the spin window is part of the timeout
        assert not wait_readable(a.fileno(), 0, spin_s=5e-3)   # zero timeout: one look, no wait
    finally:
        a.close(), b.close()


def test_data_sent_while_waiting_is_caught():
    a, b = _pair()
    sent = threading.Event()

    def later():
        sent.wait(1.0)
        b.send(b"y")

    th = threading.Thread(target=later)
    th.start()
    try:
        sent.set()
        assert wait_readable(a.fileno(), 2.0, spin_s=1e-4)
        assert a.recv(1) == b"y"
    finally:
        th.join(2.0)
        a.close(), b.close()
