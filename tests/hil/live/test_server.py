"""The live-view server in its own process, fed through the ring: the stream's fields (each
one documented in docs/live.md), the backlog a late client gets, the thinning on the server
side, a client that stops reading, the page's files, and the checks of --live."""

from __future__ import annotations

import http.client
import re
import socket

import pytest
from live_checks import documented_fields, read_events

from firmware_py.controller import FAULT_NAMES
from hil.live.address import LiveAddressError, parse_live_address
from hil.live.server import LiveServer


def put(channel, k: int, *, fault: int = 0, running: int = 1, gate_b: int = 0) -> None:
    """One sample whose values all follow from k (SLOT_FIELDS order after seq)."""
    channel.ring.put(k, 3 * k, 2 * k, 0.5 * k, -0.25 * k, 1e-4 * k, 10.0 * k, 8.0 + 1e-3 * k, channel.index,
                     k % 7, k % 5, k % 3, k % 2, fault, fault, k % 256, 1 - gate_b, gate_b, 3 if gate_b else 1,
                     running, channel.label_bytes)


@pytest.fixture
def live():
    server = LiveServer(parse_live_address("127.0.0.1:0"))
    yield server
    server.close()


def test_every_sample_comes_through_with_the_documented_fields(live):
    a = live.session("controlled")
    for k in range(0, 400, 20):
        put(a, k, fault=0b101 if k == 200 else 0)
    put(a, 399, running=0)
    a.ended()
    b = live.session("passive")
    for k in range(0, 100, 20):
        put(b, k, gate_b=1)
    events = read_events(live.port, until=lambda ev: len(ev) >= 26, timeout_s=20)
    assert len(events) == 26
    assert sorted(events[0]) == sorted(documented_fields())
    assert [e["seq"] for e in events] == list(range(1, 27))
    e = events[10]
    assert (e["session"], e["session_index"], e["tick"], e["t_s"]) == ("controlled", 0, 200, 0.2)
    assert (e["frames_tx"], e["frames_rx"], e["sprung_acc_m_s2"], e["unsprung_acc_m_s2"]) == (600, 400, 100.0, -50.0)
    assert (e["deflection_m"], e["force_cmd_n"], e["supercap_v"]) == (1e-4 * 200, 2000.0, 8.0 + 1e-3 * 200)
    assert (e["e2e_errors"], e["reply_timeouts"], e["overruns"], e["frame_errors"]) == (200 % 7, 0, 200 % 3, 0)
    assert e["fault"] == 5 and e["fault_names"] == [FAULT_NAMES[0], FAULT_NAMES[2]] == ["adc_range", "adc_stale"]
    assert (e["gate_a"], e["gate_b"], e["em_state_name"], e["digipot_code"]) == (1, 0, "charge", 200)
    assert events[20]["running"] is False and events[19]["running"] is True
    # the second session continues the run's time axis where the first ended
    assert events[21]["session"] == "passive" and events[21]["t_s"] == 0.0
    assert events[21]["run_t_s"] == pytest.approx(0.399) and events[25]["run_t_s"] == pytest.approx(0.479)
    assert events[25]["gate_b"] == 1 and events[25]["em_state_name"] == "discharge"


def test_a_late_client_gets_the_backlog_and_a_reconnect_resumes_after_its_last_id(live):
    ch = live.session("rig")
    for k in range(0, 1000, 20):
        put(ch, k)
    first = read_events(live.port, until=lambda ev: len(ev) >= 50, timeout_s=20)
    assert [e["tick"] for e in first] == list(range(0, 1000, 20))
    again = read_events(live.port, until=lambda ev: len(ev) >= 20, timeout_s=20, headers={"Last-Event-ID": "29"})
    assert [e["tick"] for e in again] == list(range(600, 1000, 20))


def test_every_n_thins_on_the_server_and_keeps_a_short_fault(live):
    ch = live.session("controlled")
    for k in range(0, 2000, 20):
        put(ch, k, fault=1 << 5 if k == 420 else 0)  # one sample with overvoltage set
    put(ch, 1999, running=0)
    events = read_events(live.port, path="/stream?every=10", until=lambda ev: ev and not ev[-1]["running"],
                         timeout_s=20)
    # the first of the session, then one in ten, then the session's last
    assert [e["tick"] for e in events] == [0, *range(200, 2000, 200), 1999]
    faulted = [e for e in events if e["fault"]]
    assert [(e["tick"], e["fault_names"]) for e in faulted] == [(600, ["overvoltage"])]
    conn = http.client.HTTPConnection("127.0.0.1", live.port, timeout=10)
    conn.request("GET", "/stream?every=0")
    assert conn.getresponse().status == 400
    conn.close()


def test_a_client_that_stops_reading_holds_up_nobody(tmp_path):
    with LiveServer(parse_live_address("127.0.0.1:0"), backlog=1000) as live:
        stalled = socket.create_connection(("127.0.0.1", live.port), timeout=10)
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stalled.sendall(b"GET /stream HTTP/1.1\r\nHost: x\r\n\r\n")
        ch = live.session("rig")
        total = 0
        for _ in range(4):  # 12000 samples, ~7 MB of JSON: far beyond the stalled socket's buffers
            for _i in range(3000):
                assert ch.ring.put(total, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1,
                                   ch.label_bytes)
                total += 1
            want = total
            read_events(live.port, timeout_s=30, until=lambda ev, w=want: ev and ev[-1]["seq"] == w)
        assert ch.ring.dropped == 0
        # now the stalled client reads: the backlog moved on, it is told how much it missed
        stalled.settimeout(10)
        data = b""
        for _ in range(100_000):
            chunk = stalled.recv(65536)
            assert chunk
            data += chunk
            if b": skipped " in data:
                break
        skipped = int(re.search(rb": skipped (\d+)", data).group(1))
        assert 0 < skipped < total
        stalled.close()


def test_the_page_and_its_files_come_from_the_package(live):
    conn = http.client.HTTPConnection("127.0.0.1", live.port, timeout=10)
    for path, kind in (("/", "text/html"), ("/static/live.js", "text/javascript"),
                       ("/static/vendor/uplot/uPlot.iife.min.js", "text/javascript"),
                       ("/static/vendor/uplot/uPlot.min.css", "text/css"),
                       ("/static/vendor/uplot/LICENSE", "text/plain")):
        conn.request("GET", path)
        resp = conn.getresponse()
        body = resp.read()
        assert resp.status == 200 and resp.getheader("Content-Type").startswith(kind), path
        assert len(body) > 100
        if path == "/":
            # nothing from another host: every script and style sheet is the server's own
            assert not re.search(rb"(src|href)=\"(https?:)?//", body)
            assert b'data-points="0"' in body
    conn.request("GET", "/static/../server.py")
    assert conn.getresponse().status == 404
    conn.close()


def test_the_server_process_ends_with_the_command(live):
    proc = live.proc
    proc.stdin.close()  # what the command's death does to the pipe
    assert proc.wait(10.0) == 0


def test_an_address_in_use_is_refused_naming_the_flag():
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    try:
        with pytest.raises(LiveAddressError, match=r"--live 127\.0\.0\.1:\d+: cannot serve there"):
            LiveServer(parse_live_address(f"127.0.0.1:{busy.getsockname()[1]}"))
    finally:
        busy.close()


@pytest.mark.parametrize("text,host,port", [("127.0.0.1:0", "127.0.0.1", 0), ("localhost:8000", "127.0.0.1", 8000),
                                            ("[::1]:65535", "::1", 65535), ("127.0.0.2:1", "127.0.0.2", 1)])
def test_loopback_addresses_are_taken(text, host, port):
    a = parse_live_address(text)
    assert (a.host, a.port, a.loopback) == (host, port, True)


@pytest.mark.parametrize("text", ["0.0.0.0:8000", "192.168.1.5:80", "example.org:80", "[2001:db8::1]:80"])
def test_a_host_other_than_loopback_needs_allow_remote(text):
    with pytest.raises(LiveAddressError, match="not a loopback address.*--live-allow-remote"):
        parse_live_address(text)
    assert not parse_live_address(text, allow_remote=True).loopback


@pytest.mark.parametrize("text", ["8000", ":8000", "127.0.0.1:", "127.0.0.1:x", "127.0.0.1:65536", "::1:80"])
def test_a_malformed_address_is_named(text):
    with pytest.raises(LiveAddressError, match=re.escape(f"--live {text!r}")):
        parse_live_address(text)
