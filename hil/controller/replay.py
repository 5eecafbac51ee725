"""Replay of a recorded session: the sensor frames of a logged run (demo, rig, fault matrix)
fed through a firmware build offline, and the commands it would send compared with those the
log holds, first difference reported.

The frames go through the session's own WireHal in the order the controller logged them: the
received frames update the HAL as they did in the run, and at each logged EHA_CMD the firmware
ticks once, as the session did just before it sent that command; after it, the HAL moves to
the next tick (in lockstep expecting the answer to that command's alive counter). The mode
comes from the log's HIL_CTRL frames. An EHA_CMD right before the closing HIL_CTRL stop that
holds the safe outputs is the session's closing safe-state command (hil.controller.session
send_safe_state), checked as such, not ticked. What was on the wire is what the firmware saw:
a wire fault injected on the controller side is in the log as the session received it."""

from __future__ import annotations

from dataclasses import dataclass, field

import can

from firmware_py import constants as fw_constants
from hil.controller.session import new_controller
from hil.controller.wirehal import WireHal
from hil.wire.codec import FrameCodec, FrameError
from hil.wire.e2e import COUNTER_NONE
from hil.wire.protocol import CMD_STOP, MODE_LOCKSTEP

COMPARED = ("DigipotCode", "GateA", "GateB", "EmState", "TickIndex")


@dataclass
class ReplayResult:
    firmware: str
    mode: str
    commands: int = 0               # EHA_CMD frames compared (ticks replayed)
    differences: int = 0
    first_difference: dict | None = None
    safe_state_commands: int = 0
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"firmware": self.firmware, "mode": self.mode, "commands": self.commands,
                "differences": self.differences, "first_difference": self.first_difference,
                "safe_state_commands": self.safe_state_commands, "notes": self.notes}


def _closing_safe_state(frames: list[can.Message], i: int, codec: FrameCodec, signals: dict) -> bool:
    """Whether the EHA_CMD at index i is the session's closing safe-state command."""
    if (signals["GateA"], signals["GateB"], signals["DigipotCode"]) != (0, 0, int(fw_constants.DIGIPOT_PASSIVE_CODE)):
        return False
    ctrl_id = codec.spec("HIL_CTRL").frame_id
    for f in frames[i + 1:]:
        if not f.is_rx:
            if f.arbitration_id != ctrl_id:
                return False
            try:
                return codec.decode(f, scaling=False).signals["Command"] == CMD_STOP
            except FrameError:
                return False
    return True     # the last frame of the log: the run ended right after it


def replay(frames: list[can.Message], *, firmware: str = "py", policy: int = 0,
           codec: FrameCodec | None = None) -> ReplayResult:
    codec = codec or FrameCodec()
    ids = {s.frame_id: s.name for s in codec.specs}
    mode = MODE_LOCKSTEP
    for f in frames:
        if not f.is_rx and ids.get(f.arbitration_id) == "HIL_CTRL":
            try:
                mode = codec.decode(f, scaling=False).signals["Mode"]
                break
            except FrameError:
                continue
    res = ReplayResult(firmware, "lockstep" if mode == MODE_LOCKSTEP else "realtime")
    ctl = new_controller(firmware, policy)
    hal = WireHal(codec)
    hal.expected_echo = COUNTER_NONE if mode == MODE_LOCKSTEP else None
    handlers = {"EHA_SENSOR_A": hal.sensor_a, "EHA_SENSOR_B": hal.sensor_b, "EHA_VEHICLE": hal.vehicle}
    # a session that played the vehicle logged its own EHA_VEHICLE as sent and read it back; the
    # peer's vehicle frames it did not use
    vid = codec.spec("EHA_VEHICLE").frame_id
    played = any(not f.is_rx and f.arbitration_id == vid for f in frames)
    if played:
        del handlers["EHA_VEHICLE"]
    for i, f in enumerate(frames):
        name = ids.get(f.arbitration_id)
        if played and not f.is_rx and f.arbitration_id == vid:
            try:
                hal.vehicle(codec.decode(f, scaling=False))
            except FrameError:
                pass
            continue
        if f.is_rx:
            try:
                frame = codec.decode(f, scaling=False)
            except FrameError:
                if name in handlers:
                    hal.crc_failed(name)
                continue
            handler = handlers.get(frame.name)
            if handler is not None:
                handler(frame)
            continue
        if name != "EHA_CMD":
            continue
        logged = codec.decode(f, scaling=False)
        closing = logged.signals["TickIndex"] == res.commands & 0xFFFF and _closing_safe_state(frames, i, codec,
                                                                                              logged.signals)
        if closing:
            res.safe_state_commands += 1
            continue
        ctl.tick(hal)
        mine = {"DigipotCode": hal.digipot_code, "GateA": int(hal.gate_a), "GateB": int(hal.gate_b),
                "EmState": int(ctl.em_state), "TickIndex": res.commands & 0xFFFF}
        theirs = {k: logged.signals[k] for k in COMPARED}
        if mine != theirs:
            res.differences += 1
            if res.first_difference is None:
                res.first_difference = {"tick": res.commands, "frame_index": i, "logged": theirs, "replayed": mine}
        res.commands += 1
        if mode == MODE_LOCKSTEP:
            hal.expected_echo = logged.counter
        hal.next_tick()
    if res.commands == 0:
        res.notes.append("the log holds no EHA_CMD: nothing to replay")
    return res
