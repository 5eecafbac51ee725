"""The actuator's own protections, over the wire: the plant's watchdog falls back to the
passive load with both gates off after 20 steps without a valid command and leaves
it on the next one; a command with both gates on (shoot-through) is refused by opening both."""

from __future__ import annotations

import csv

from firmware_py.controller import Controller
from hil.controller.session import LockstepSession
from hil.transport import CanTransport
from hil.wire.codec import FrameCodec

CODEC = FrameCodec()
# the design (docs/wire.md, The actuator's protections): the watchdog takes over after 20 plant
# steps without a valid command, 20 ms at the 1 kHz plant step
WATCHDOG_AFTER_STEPS = 20


def _truth(path):
    with open(path, newline="") as f:
        return {int(r["step"]): (int(r["digipot_code"]), int(r["gate_a"]), int(r["gate_b"])) for r in csv.DictReader(f)}


def _raw_command(session: LockstepSession, values: dict, *, corrupt: bool = False) -> None:
    """One EHA_CMD outside the firmware (a broken or hostile controller), then its answer."""
    msg = CODEC.encode("EHA_CMD", values, session.counters.next("EHA_CMD"), scaling=False)
    if corrupt:
        msg.data[0] ^= 0xFF      # the CRC-8 no longer matches: the period counts, its content not
    session.transport.send(msg)
    session.hal.expected_echo = None
    assert session._wait_for("EHA_SENSOR_A", 5.0)


def _session(plants, tmp_path, tag):
    truth = tmp_path / f"{tag}.csv"
    proc = plants("--transport", "slcan", "--port", "0", "--duration", "5", "--truth", str(truth))
    link = CanTransport("slcan", proc.url, 1_000_000)
    session = LockstepSession(link, Controller())
    session.start(seed=3)
    return proc, link, session, truth


def test_watchdog_takes_over_after_missed_commands_and_lets_go_on_the_next(plants, tmp_path):
    proc, link, session, truth = _session(plants, tmp_path, "wd")
    try:
        session.run(50)
        first_bad = session.tick_index
        missed = WATCHDOG_AFTER_STEPS + 15
        for k in range(missed):
            _raw_command(session, {"DigipotCode": 7, "GateA": 1, "GateB": 0, "EmState": 1, "TickIndex": first_bad + k},
                         corrupt=True)
        # valid again: the first one's alive counter jumped over the lost ones, so E2E rejects it
        # once and resynchronises (hil.wire.e2e); the second is in sequence and is applied
        for j in (0, 1):
            _raw_command(session, {"DigipotCode": 7, "GateA": 1, "GateB": 0, "EmState": 1,
                                   "TickIndex": first_bad + missed + j})
        session.stop()
    finally:
        link.close()
    assert proc.stop(10.0) == 0
    s = proc.summary
    assert s["watchdog_after_steps"] == WATCHDOG_AFTER_STEPS
    assert s["watchdog_trips"] == 1 and s["e2e_errors"] == missed + 1
    # the plant stepped `missed` + 1 periods without a usable command; from the
    # WATCHDOG_AFTER_STEPS-th on, passive
    assert s["watchdog_steps"] == missed + 1 - WATCHDOG_AFTER_STEPS + 1
    rows = _truth(truth)
    # the steps without a usable command are first_bad + 1 .. first_bad + missed + 1; the
    # watchdog holds the last command through the 19 first and is on from the 20th
    passive = rows[first_bad + missed + 1]      # the last step under the watchdog
    assert passive[1:] == (0, 0)
    watched = [k for k in range(first_bad + 1, first_bad + missed + 2) if rows[k] == passive]
    assert watched == list(range(first_bad + WATCHDOG_AFTER_STEPS, first_bad + missed + 2))
    held_before = rows[first_bad + 1]           # still the last valid command's load and gates
    assert held_before != passive
    assert rows[first_bad + missed + 2] == (7, 1, 0)    # the next usable command is applied again


def test_shoot_through_is_refused_by_opening_both_gates_and_counted(plants, tmp_path):
    proc, link, session, truth = _session(plants, tmp_path, "st")
    try:
        session.run(20)
        k = session.tick_index
        _raw_command(session, {"DigipotCode": 9, "GateA": 1, "GateB": 1, "EmState": 1, "TickIndex": k})
        session.stop()
    finally:
        link.close()
    assert proc.stop(10.0) == 0
    assert proc.summary["shoot_through"] == 1 and proc.summary["watchdog_trips"] == 0
    assert _truth(truth)[k + 1] == (9, 0, 0)
