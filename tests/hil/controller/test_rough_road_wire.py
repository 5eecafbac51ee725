"""Control on the roughest road the plant takes, through the wire: ISO 8608 class E at 40 m/s
for 10 s, the plant process over socketcand, the firmware in this process. The road drives both
accelerometers to their full scale and the suspension into its end stops; a healthy sensor
never sends the firmware to its safe state (docs/firmware.md#clipped-readings)."""

from __future__ import annotations

import csv

from lockstep_runs import run_lockstep

from firmware_py.controller import CLIP_SPRUNG_ACC, CLIP_UNSPRUNG_ACC
from hil.wire.codec import FrameCodec
from hil.wire.log import read_log
from plant_sim.params import load_params

CODEC = FrameCodec()


def test_class_e_at_40_m_s_for_10_s_keeps_control_and_reports_the_clipping(plants, tmp_path):
    ticks = 10_000
    truth = tmp_path / "truth.csv"
    session, proc, ctrl_log, _ = run_lockstep(
        plants, tmp_path, "e40", seed=1, ticks=ticks, transport="socketcand",
        plant_args=("--road", "E", "--speed", "40", "--duration", "10", "--supercap-initial-v", "8.95",
                    "--truth", str(truth)))
    m = session.metrics()
    assert m["ticks"] == ticks and m["reply_timeouts"] == 0 and m["e2e_errors"] == 0
    # no fault bit at any tick: the fault word never left 0, so the safe state never came
    assert [ev.to_dict() for ev in session.fault_events] == []
    cmd, status = CODEC.spec("EHA_CMD").frame_id, CODEC.spec("EHA_STATUS").frame_id
    gates_a = gates_b = 0
    clipped = []
    for f in read_log(ctrl_log):
        if f.arbitration_id == cmd and not f.is_rx:
            v = CODEC.decode(f).signals
            gates_a += v["GateA"]
            gates_b += v["GateB"]
            assert not (v["GateA"] and v["GateB"])
        elif f.arbitration_id == status and not f.is_rx:
            v = CODEC.decode(f).signals
            assert v["FaultCode"] == 0
            clipped.append(v["AdcClipped"])
    # both MOSFETs switched: the bank charged through A past 9 V and discharged through B
    assert gates_a > 0 and gates_b > 0
    # the saturation went out on the wire: statuses naming the clipped accelerometers
    seen = 0
    for c in clipped:
        seen |= c
    assert seen & CLIP_SPRUNG_ACC and seen & CLIP_UNSPRUNG_ACC
    assert sum(1 for c in clipped if c) >= 10
    # and the suspension went into its end stops (plant truth), inside the deflection sensor's range
    stops = load_params("paper_table1").end_stops
    with truth.open(newline="") as fh:
        defl = [float(r["suspension_deflection_m"]) for r in csv.DictReader(fh)]
    assert len(defl) >= ticks
    assert min(defl) < -stops.bump_travel_m and max(defl) > stops.rebound_travel_m
    assert max(abs(d) for d in defl) < 0.15
