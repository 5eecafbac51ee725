"""Real-time session against the plant process in real-time mode (separate OS process, SLCAN
socket). Behaviour only: the timing figures belong to `make bench`, these tests hold on a
loaded machine. Waits are on frames and stdout lines with timeouts."""

from __future__ import annotations

import time

import pytest

from firmware_py import constants
from firmware_py.controller import FAULT_ADC_STALE, Controller
from hil.controller.faults import FaultTransport, WireFault
from hil.controller.realtime import RealtimeSession, percentile
from hil.controller.spawn import PlantProcess
from hil.transport import CanTransport
from hil.wire.codec import FrameCodec
from hil.wire.log import FrameLog, read_log

CODEC = FrameCodec()


@pytest.fixture
def realtime_plant():
    proc = PlantProcess(["--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "60",
                         "--seed", "2"])
    yield proc
    if proc.proc.returncode is None:
        proc.terminate(5.0)  # only the process this test started, by its pid


def _plant_steps_seen(link, log, n_frames: int, timeout_s: float) -> list[int]:
    """PlantStep of the EHA_SENSOR_B frames among the next frames (the controller is silent;
    the frames still go to the session's log)."""
    steps, seen, deadline = [], 0, time.monotonic() + timeout_s
    while seen < n_frames and time.monotonic() < deadline:
        msg = link.recv(0.1)
        if msg is None:
            continue
        seen += 1
        log.rx(msg)
        if msg.arbitration_id == CODEC.spec("EHA_SENSOR_B").frame_id:
            steps.append(CODEC.decode(msg, scaling=False).signals["PlantStep"])
    return steps


def test_plant_runs_on_when_commands_stop_and_the_firmware_times_out_to_the_safe_state(realtime_plant, tmp_path):
    link = CanTransport("slcan", realtime_plant.url, 1_000_000)
    ft = FaultTransport(link, CODEC)
    log = FrameLog(tmp_path / "rt.blf")
    ctl = Controller()
    session = RealtimeSession(ft, ctl, codec=CODEC, log=log)
    try:
        session.start(seed=2)
        session.run(300)
        # the controller goes silent: no EHA_CMD; the plant keeps stepping on its own clock
        steps = _plant_steps_seen(ft, log, 300, timeout_s=20.0)
        assert len(steps) >= 10 and steps == sorted(steps) and steps[-1] - steps[0] >= 100
        # its sensor frames then stop reaching the firmware: it must time out to the safe state
        ft.inject(WireFault("drop", frames=("EHA_SENSOR_A", "EHA_SENSOR_B")))
        first = session.tick_index
        words: dict[int, int] = {}  # fault word after each tick (read before the next one)
        session.run(40, before_tick=lambda k: words.__setitem__(k - 1, ctl.fault))
        words[session.tick_index - 1] = ctl.fault
        session.stop()
    finally:
        ft.close()
        log.close()
    assert realtime_plant.stop(10.0) == 0
    summary = realtime_plant.summary
    assert summary["reason"] == "stop_frame"
    assert summary["steps"] > session.tick_index + 100  # it ran on while the commands stopped
    # whatever the loaded host did before: from the drop on, the safe state within the stale limit, and held
    late = first + constants.FAULT_STALE_TICKS
    assert all(words[k] & FAULT_ADC_STALE for k in range(late, first + 40)), words
    hal = session.hal
    assert ctl.fault & FAULT_ADC_STALE
    assert (hal.gate_a, hal.gate_b, hal.digipot_code) == (False, False, constants.DIGIPOT_PASSIVE_CODE)
    rec = session.record()
    assert rec["mode"] == "realtime"
    t = rec["timing"]
    assert t["ticks"] == 340 and t["period_us"] == 1000.0
    for key in ("period_jitter_us", "release_lateness_us"):
        assert 0 <= t[key]["p50"] <= t[key]["p99"] <= t[key]["max"]
    assert 0 <= t["overrun_pct"] and t["controller_cpu_us_per_tick"] > 0
    # every frame the session sent or received is in the log
    m = rec["metrics"]
    assert len(read_log(tmp_path / "rt.blf")) == log.frames_logged == m["frames_tx"] + m["frames_rx"]


def test_a_closed_link_is_a_fault_event_and_the_tick_never_raises(realtime_plant):
    link = CanTransport("slcan", realtime_plant.url, 1_000_000)
    ft = FaultTransport(link, CODEC)
    ctl = Controller()
    session = RealtimeSession(ft, ctl, codec=CODEC)
    session.start(seed=2)
    session.run(50)
    ft.inject(WireFault("disconnect"))
    session.run(10)  # sends fail: recorded, the firmware reads HAL_ERROR and goes safe
    ft.close()
    links = [e for e in session.fault_events if e.source == "link"]
    assert len(links) == 1 and "disconnected" in links[0].detail
    assert ctl.fault & FAULT_ADC_STALE and not session.hal.gate_a and not session.hal.gate_b
    assert session.record()["fault_events"][-1]["source"] in ("link", "firmware")
    assert realtime_plant.stop(10.0) == 0 and realtime_plant.summary["reason"] == "peer_disconnected"


def test_percentile_nearest_rank():
    assert percentile([], 99) == 0.0
    assert percentile([5], 50) == 5.0
    values = list(range(1, 101))
    assert percentile(values, 50) == 50.0 and percentile(values, 99) == 99.0 and percentile(values, 100) == 100.0
