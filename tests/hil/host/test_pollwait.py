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


def test_polling_only_while_other_work_leaves_a_core_for_each_end(tmp_path):
    from hil.host.pollwait import SpareCores
    two = SpareCores(path=str(tmp_path / "none"), cores=2)
    assert two.decide(2) is True      # the two ends alone
    assert two.decide(3) is False     # one more runnable task: block
    assert two.decide(1) is True      # the peer asleep, nothing else
    four = SpareCores(path=str(tmp_path / "none"), cores=4)
    assert four.decide(3) is True and four.decide(4) is True and four.decide(5) is False


def test_the_decision_is_refreshed_every_sample_from_the_file(tmp_path):
    from hil.host.pollwait import SpareCores
    f = tmp_path / "loadavg"
    f.write_text("0.50 0.40 0.30 3/120 999\n")
    h = SpareCores(path=str(f), every=4, cores=2)
    assert h.runnable() == 3
    assert [h.allows_polling() for _ in range(4)] == [False] * 4 and h.samples == 1
    f.write_text("0.50 0.40 0.30 2/120 999\n")   # the same file, rewritten in place: read anew
    assert h.allows_polling() is True and h.samples == 2


def test_an_unreadable_count_keeps_polling_and_the_fixed_modes_do_not_look(tmp_path):
    from hil.host.pollwait import SpareCores
    (tmp_path / "bad").write_text("garbage\n")
    for path in (tmp_path / "missing", tmp_path / "bad"):
        h = SpareCores(path=str(path), every=1, cores=2)
        assert h.runnable() is None and h.allows_polling() is True
    h = SpareCores(path=str(tmp_path / "missing"), cores=64, mode="block")
    assert h.allows_polling() is False and h.samples == 0
    h.mode = "poll"
    assert h.allows_polling() is True


def test_this_hosts_loadavg_counts_this_process():
    from hil.host.pollwait import HOST
    n = HOST.runnable()
    assert n is None or n >= 1
