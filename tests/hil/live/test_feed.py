"""The loop's side of the live view in a real lockstep session (plant process, SLCAN socket):
one sample every 20 ticks and the session's last, each carrying what the loop sent at that
tick (checked against the frame log) and the faults of the ticks it stands for (checked
against the session record)."""

from __future__ import annotations

from live_checks import read_events

from firmware_py.controller import FAULT_NAMES
from hil.controller.runner import LockstepRun, run_lockstep
from hil.live.address import parse_live_address
from hil.live.server import LiveServer
from hil.wire.codec import FrameCodec
from hil.wire.log import read_log

TICKS = 1000


def test_a_lockstep_session_publishes_what_it_did(tmp_path):
    codec = FrameCodec()
    with LiveServer(parse_live_address("127.0.0.1:0")) as live:
        outcome = run_lockstep(LockstepRun(out_dir=str(tmp_path), ticks=TICKS, seed=3, supercap_initial_v=8.95,
                                           plant_faults=("adc_range@400-450",)),
                               live=live.session("controlled"))
        events = read_events(live.port, until=lambda ev: ev and not ev[-1]["running"], timeout_s=30)
    rec = outcome.record
    assert list(rec["configuration"]["plant_faults"]) == ["adc_range@400-450"]
    assert [e["tick"] for e in events] == [*range(0, TICKS, 20), TICKS - 1]
    assert all(e["session"] == "controlled" and e["dropped"] == 0 for e in events)
    last = events[-1]
    m = rec["metrics"]
    assert (last["frames_tx"], last["frames_rx"], last["e2e_errors"], last["reply_timeouts"]) == \
        (m["frames_tx"], m["frames_rx"], m["e2e_errors"], m["reply_timeouts"])
    # each sample's outputs are those of the EHA_CMD the loop sent at its tick
    cmd_id = codec.spec("EHA_CMD").frame_id
    cmds = {}
    for f in read_log(outcome.log_path):
        if not f.is_rx and f.arbitration_id == cmd_id:
            s = codec.decode(f, scaling=False).signals
            cmds.setdefault(s["TickIndex"], (s["DigipotCode"], s["GateA"], s["GateB"]))
    for e in events[:-1]:
        assert (e["digipot_code"], e["gate_a"], e["gate_b"]) == cmds[e["tick"]], e["tick"]
    assert {e["gate_b"] for e in events} == {0, 1}  # started at 8.95 V, the bank crossed 9 V
    # the fault word of a sample is the OR over its 20 ticks: every fault the record has shows
    bit = 1 << FAULT_NAMES.index("adc_range")
    set_at = [ev["tick"] for ev in rec["fault_events"] if ev["source"] == "firmware" and ev["fault"] & bit]
    assert set_at, rec["fault_events"]
    for tick in set_at:
        covering = next(e for e in events if e["tick"] >= tick)
        assert "adc_range" in covering["fault_names"], (tick, covering)
