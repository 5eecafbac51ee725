"""Controller-side lockstep session: firmware_py's `Controller.tick(hal)` bound to a transport.

`WireHal` (hil.controller.wirehal) implements firmware_py.hal.Hal over the frames of
hil/eha.dbc: the plant's sensor and vehicle frames fill the ADC, speed and drive-mode buffers,
the firmware's outputs become the EHA_CMD frame.
`LockstepSession` runs the loop, one control period per round trip:

    tick k:  controller.tick(hal)                     reads the sensor frames of plant step k
             [EHA_STATUS, EHA_ESTIMATE every 10th tick]
             EHA_CMD(TickIndex = k)                   -> the plant applies it for one period
             wait for EHA_SENSOR_A of step k+1        (EHA_SENSOR_B / HIL_DIAG come before it)

Time in the session is the tick index (deterministic); the only wall clock is the reply
timeout. What the HAL returns is `hil.controller.wirehal.WireHal`'s (re-exported here, with
its timeouts).

The firmware's fault manager takes it from there (safe state). A lost reply is waited for
`reply_timeout_s` (wall clock) and then the tick goes on with what the HAL has.

Every frame in both directions goes to the FrameLog; `record()` gives the session record.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import can

from eha_common.errors import InputError
from firmware_py import constants as fw_constants
from firmware_py.controller import MODE_NAMES, POLICY_LQG, POLICY_PAPER_RULE, POLICY_PASSIVE, Controller
from hil.controller.wirehal import (  # noqa: F401 - re-exported: the sessions' HAL and its timeouts
    MAX_DELTA_COUNTER,
    SENSOR_A_TIMEOUT_TICKS,
    SENSOR_B_TIMEOUT_TICKS,
    VEHICLE_TIMEOUT_TICKS,
    WireHal,
)
from hil.host.stopping import StopRequest
from hil.transport import Transport, TransportClosedError, TransportError
from hil.wire.codec import FrameCodec, FrameCrcError, FrameError
from hil.wire.e2e import COUNTER_NONE, AliveCounters
from hil.wire.log import FrameLog
from hil.wire.protocol import ACK_DONE, CMD_RESET, CMD_START, CMD_STOP, HELLO_MATCH, MODE_LOCKSTEP

STATUS_EVERY_TICKS = 10
# how long a session waits for HIL_HELLO_ACK before it records the peer as unchecked
HELLO_TIMEOUT_S = 1.0
CONTROL_PERIOD_US = int(round(fw_constants.CONTROL_PERIOD_S * 1e6))

EST_SIGNALS = ("EstDeflection", "EstSprungVel", "EstTyreDeflection", "EstUnsprungVel")


class SessionError(TransportError):
    """The session cannot go on (no answer to a control frame, link down at start)."""


@dataclass
class FaultEvent:
    """A change of the firmware's fault word (source "firmware"), or a wire failure the
    session saw (source "link": the link went down, "device": one failed send/receive): the
    firmware learns of those through HAL_ERROR on its next read, never by an exception."""

    tick: int
    fault: int  # the firmware's fault word after this tick
    previous: int
    source: str = "firmware"
    detail: str = ""

    def to_dict(self) -> dict:
        return {"tick": self.tick, "fault": self.fault, "previous": self.previous, "source": self.source,
                "detail": self.detail}


@dataclass
class SessionCounters:
    reply_timeouts: int = 0
    e2e_errors: int = 0
    frame_errors: int = 0
    plant_diag: dict = field(default_factory=dict)
    last_errors: list = field(default_factory=list)

    def error(self, kind: str, detail: str) -> None:
        if kind == "e2e":
            self.e2e_errors += 1
        else:
            self.frame_errors += 1
        if len(self.last_errors) < 32:
            self.last_errors.append(f"{kind}: {detail}")


@dataclass(frozen=True)
class SessionRun:
    """What every end-to-end run (hil.controller.runner.LockstepRun, hil.controller.realtime.RealtimeRun) is asked
    for; each adds its own fields (keyword-only)."""

    out_dir: str
    ticks: int
    seed: int = 1
    policy: int = 0  # firmware_py.controller POLICY_*
    log_name: str = "frames.blf"  # .blf or .asc
    firmware: str = "py"  # FIRMWARE_BUILDS: the Python model or the C build
    # POLICY_PASSIVE's code when not the set's (a fixed resistor elsewhere on the digipot; the
    # Python build only: the C build's constants are compiled in)
    passive_code: int | None = None


class DbcMismatchError(InputError):
    """The plant (or rig) at the other end uses another DBC than this controller: refused,
    both hashes named (exit 2)."""


def firmware_build_id() -> str:
    """The firmware_py build: 16 hex digits of the SHA-256 over its sources and its generated
    constants (what a flashed image's build id stands for)."""
    root = Path(fw_constants.__file__).resolve().parent
    h = hashlib.sha256()
    for name in ("controller.py", "calibration.py", "hal.py", "constants.py"):
        h.update(name.encode() + b"\0" + (root / name).read_bytes())
    return h.hexdigest()[:16]


FIRMWARE_BUILDS = ("py", "c", "arm")
# the firmware's control policies by the names commands and campaign files give them
FIRMWARE_POLICIES = {"lqg": POLICY_LQG, "paper_rule": POLICY_PAPER_RULE, "passive": POLICY_PASSIVE}


class FirmwareBuildError(InputError):
    """A firmware build that cannot run here (unknown, or the C library not built)."""


def add_firmware_argument(parser) -> None:
    """`--firmware py|c|arm`, as every command that runs a session takes it."""
    parser.add_argument("--firmware", choices=FIRMWARE_BUILDS, default="py",
                        help="the firmware that runs: py (firmware_py, the model), c (firmware_c, the C99 "
                             "build; `make c-lib`) or arm (its Cortex-M4F image on QEMU's mps2-an386, the "
                             "tick over the emulated UART; `make pil`)")


def new_controller(build: str = "py", policy: int = 0, passive_code: int | None = None):
    """The firmware of `build`: "py" (firmware_py, the model), "c" (firmware_c, the C99
    build through its ctypes binding) or "arm" (the Cortex-M4F image of the same C on QEMU,
    hil.controller.pil); all have the same surface behind the same HAL.
    `passive_code`: another fixed code for POLICY_PASSIVE (and the safe state), Python only."""
    if passive_code is not None:
        if build != "py":
            raise FirmwareBuildError(f"--firmware {build}: another passive code needs the Python build (the C "
                                     f"build's constants are compiled in)")
        if not 0 <= int(passive_code) <= 255:
            raise FirmwareBuildError(f"passive code {passive_code}: expected a digipot code 0..255")
        import types
        ns = types.SimpleNamespace(**{k: getattr(fw_constants, k) for k in dir(fw_constants) if k.isupper()})
        ns.DIGIPOT_PASSIVE_CODE = int(passive_code)
        return Controller(policy=policy, constants=ns)
    if build == "py":
        return Controller(policy=policy)
    if build == "arm":
        from hil.controller.pil import PilController, PilError, PilLinkError  # starts QEMU: only when asked

        try:
            return PilController(policy=policy)
        except (PilError, PilLinkError) as exc:
            raise FirmwareBuildError(f"--firmware arm: {exc}") from None
    if build == "c":
        import firmware_c  # loads the shared library: only when the C build is asked for

        try:
            return firmware_c.Controller(policy=policy)
        except firmware_c.LibraryMissingError as exc:
            raise FirmwareBuildError(f"--firmware c: {exc}") from None
    raise FirmwareBuildError(f"--firmware {build!r}: expected one of {', '.join(FIRMWARE_BUILDS)}")


def firmware_identity(controller=None) -> dict:
    """Which firmware build ran: "py", "c" or "arm", its build id (firmware_py: the sources and
    constants, firmware_c: the shared library's SHA-256, arm: the image's SHA-256, with the
    QEMU command line it ran under), and the hashes of the parameter set, calibration and
    design file its constants were generated from."""
    out = {"build": "py", "build_id": firmware_build_id(), "params_hash": fw_constants.PARAM_HASH,
           "calibration_hash": fw_constants.CALIBRATION_HASH, "design_hash": fw_constants.DESIGN_HASH}
    image = getattr(controller, "image", None)
    if image is not None and hasattr(image, "sha256"):
        out.update(build="arm", build_id=image.sha256[:16], image=str(image.path), image_sha256=image.sha256,
                   c_build=image.build_id, qemu=image.qemu_command)
        return out
    library = getattr(controller, "library", None)
    if library is not None and hasattr(library, "sha256"):
        out.update(build="c", build_id=library.sha256[:16], library=str(library.path), c_build=library.build_id)
    return out


def attach_xcp(session, xcp, *, lossless: bool, inline_send: bool = False, wait_s: float = 0.0) -> bool:
    """`xcp` (hil.xcp.XcpEndpoint; flags: XcpSlave.attach) measures `session`'s firmware from its next
    tick; with `wait_s` > 0 wait that long for the master to start DAQ. Whether it did."""
    xcp.slave.attach(session.controller, session, lossless=lossless, inline_send=inline_send)
    session.xcp = xcp.slave
    if getattr(xcp, "transport", "tcp") == "can":
        # XCP on CAN: the master's frames come on this session's bus, so the wait receives them
        session.attach_xcp_can(xcp.server, realtime=inline_send)
        return session.serve_xcp_until(xcp.slave.daq_started, wait_s) if wait_s > 0 else \
            xcp.slave.daq_started.is_set()
    return xcp.slave.daq_started.wait(wait_s) if wait_s > 0 else xcp.slave.daq_started.is_set()


class LockstepSession:
    """One controller against one plant over one transport, in lockstep.

    `controller` is a firmware_py Controller (anything with `tick(hal) -> fault` and the
    attributes `digipot_code, gate_a, gate_b, fault, em_state, force_cmd_n, estimate`)."""

    mode = MODE_LOCKSTEP  # the HIL_CTRL Mode this session asks the plant for

    def __init__(self, transport: Transport, controller, *, codec: FrameCodec | None = None,
                 log: FrameLog | None = None, reply_timeout_s: float = 2.0, vehicle_mode: int | None = None) -> None:
        self.transport = transport
        self.controller = controller
        self.codec = codec or FrameCodec()
        self.log = log
        self.reply_timeout_s = reply_timeout_s
        self.hal = WireHal(self.codec)
        self.counters = AliveCounters()
        self.stats = SessionCounters()
        self.tick_index = 0
        self.fault_events: list[FaultEvent] = []
        self.acks: list[dict] = []
        self.wall_s = 0.0
        self.firmware_s = 0.0  # wall time inside controller.tick (the rest is wire + plant)
        self._clipped_since_status = 0  # CLIP_* bits of the ticks since the last EHA_STATUS
        # set when a stop request ended the run early: {"reason": "sigterm"|..., "at_tick": k}
        self.stop_info: dict | None = None
        self.hello_ack: dict | None = None
        self.peer_identity: dict = {"checked": False, "dbc_hash": None, "controller_dbc_hash": self.codec.dbc_hash}
        self._last_fault = 0
        self._link_reported = False
        # hil.controller.livefeed.LiveFeed: display samples for the live view (docs/live.md), or None
        self.live = None
        # hil.xcp.slave.XcpSlave (docs/xcp.md) or None: its lock is held through each tick, DAQ at its end
        self.xcp = None
        # hil.xcp.can.XcpCanServer or None: XCP on CAN on this session's own bus (attach_xcp_can)
        self.xcp_can = None
        c = self.codec
        # the DriveMode this session sends as the vehicle (None: the peer plays the vehicle)
        self.vehicle_mode = vehicle_mode
        self._vehicle_every = c.spec("EHA_VEHICLE").cycle_time_ms
        self.peer_vehicle_frames = 0   # vehicle frames of the peer not used (this session plays the vehicle)
        self._last_mode = int(getattr(controller, "drive_mode", 0))
        self.mode_events: list[dict] = []   # {"tick", "mode", "from"}: each switch of the firmware's mode
        self._ids = {s.frame_id: s.name for s in c.specs}
        self._handlers: dict[str, Callable] = {
            "EHA_SENSOR_A": self.hal.sensor_a,
            "EHA_SENSOR_B": self.hal.sensor_b,
            "EHA_VEHICLE": self._vehicle,
            "HIL_DIAG": self._diag,
            "HIL_ACK": self._ack,
            "HIL_HELLO_ACK": self._hello_ack,
        }

    # -- frames ----------------------------------------------------------------------------
    def _send(self, name: str, values: dict, *, scaling: bool = False) -> int:
        counter = self.counters.next(name)
        msg = self.codec.encode(name, values, counter, scaling=scaling)
        self.transport.send(msg)
        if self.log is not None:
            self.log.tx(msg)
        return counter

    def _receive(self, msg: can.Message) -> str | None:
        """Log, decode and dispatch one received frame; its message name, None if rejected."""
        if self.log is not None:
            self.log.rx(msg)
        try:
            frame = self.codec.decode(msg, scaling=False)
        except FrameCrcError as exc:
            self.stats.error("e2e", str(exc))
            name = self._ids.get(msg.arbitration_id)
            self.hal.crc_failed(name or "")
            return None
        except FrameError as exc:
            if self.codec.is_xcp(msg):  # XCP on CAN: the slave's, or a master's talk to another node
                xcp_can = self.xcp_can
                if xcp_can is not None and xcp_can.handles(msg):
                    xcp_can.on_frame(msg)
                return None
            self.stats.error("frame", str(exc))
            return None
        handler = self._handlers.get(frame.name)
        if handler is not None:
            handler(frame)
        return frame.name

    def _send_frame(self, ident: int, data: bytes) -> None:
        """A classic frame that is not the codec's (XCP on CAN), sent and logged like the others."""
        msg = can.Message(arbitration_id=ident, is_extended_id=False, dlc=len(data), data=data)
        self.transport.send(msg)
        if self.log is not None:
            self.log.tx(msg)

    def attach_xcp_can(self, server, *, realtime: bool = False) -> None:
        """Serve `server` (hil.xcp.can.XcpCanServer) on this session's bus: the master's frames
        are answered as they are received (between ticks), the DTOs go out between ticks: in
        lockstep all of them after the tick's commands, in real time in the loop's waits, a
        bounded number a period (hil.xcp.can.RT_FRAMES_PER_TICK)."""
        from hil.xcp.can import RT_FRAMES_PER_TICK

        server.bind(self._send_frame, limit_per_tick=RT_FRAMES_PER_TICK if realtime else None)
        self.xcp_can = server

    def serve_xcp_until(self, event, timeout_s: float) -> bool:
        """Before the first tick: receive (and so answer the XCP master) until `event` is set or
        `timeout_s` passed; whether it was set. Other frames are handled as at any time."""
        deadline = time.monotonic() + timeout_s
        while not event.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                msg = self.transport.recv(min(left, 0.05))
            except TransportClosedError:
                return event.is_set()
            if msg is not None:
                self._receive(msg)
        return True

    def _vehicle(self, frame) -> None:
        if self.vehicle_mode is None:
            self.hal.vehicle(frame)
        else:
            self.peer_vehicle_frames += 1

    def _send_vehicle(self) -> None:
        """This session as the vehicle: one EHA_VEHICLE out, and the same frame into its own HAL."""
        counter = self.counters.next("EHA_VEHICLE")
        msg = self.codec.encode("EHA_VEHICLE", {"DriveMode": int(self.vehicle_mode)}, counter)
        self.transport.send(msg)
        if self.log is not None:
            self.log.tx(msg)
        self.hal.vehicle(self.codec.decode(msg, scaling=False))

    def _diag(self, frame) -> None:
        self.stats.plant_diag = dict(frame.signals)

    def _ack(self, frame) -> None:
        self.acks.append(dict(frame.signals))

    def _hello_ack(self, frame) -> None:
        self.hello_ack = dict(frame.signals)

    def hello(self, timeout_s: float = HELLO_TIMEOUT_S) -> dict:
        """Tell the plant this side's DBC hash and firmware build, and check its DBC: a plant
        with another DBC is refused (DbcMismatchError, both hashes). A peer that does not
        answer within `timeout_s` (a rig whose software predates HIL_HELLO) is recorded as
        unchecked; the session goes on. Returns what `peer_identity` records."""
        own = self.codec.dbc_hash
        self._send("HIL_HELLO", {"CtrlDbcHash": int(own, 16), "CtrlFirmwareBuild": int(firmware_build_id()[:4], 16)})
        self.hello_ack = None
        self._wait_for("HIL_HELLO_ACK", timeout_s)
        if self.hello_ack is None:
            self.peer_identity = {"checked": False, "dbc_hash": None, "controller_dbc_hash": own}
            return self.peer_identity
        theirs = f"{self.hello_ack['PlantDbcHash']:08x}"
        self.peer_identity = {"checked": True, "dbc_hash": theirs, "controller_dbc_hash": own}
        if theirs != own or self.hello_ack["HelloResult"] != HELLO_MATCH:
            raise DbcMismatchError(f"DBC mismatch: this controller's {self.codec.dbc_path} has hash {own}, the plant's "
                                   f"DBC has hash {theirs}; both ends must use the same DBC")
        return self.peer_identity

    def _wait_for(self, name: str, timeout_s: float) -> bool:
        """Receive until a valid frame `name` arrived (True) or the timeout passed (False).
        For EHA_SENSOR_A only the answer to the expected command counts (WireHal.a_new)."""
        deadline = time.monotonic() + timeout_s
        recv = self.transport.recv
        hal = self.hal
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            msg = recv(left)
            if msg is None:
                return False
            got = self._receive(msg)
            if name == "EHA_SENSOR_A":
                if hal.a_new:
                    return True
                if hal.a_error:
                    return False  # the answer came but failed E2E: this tick reads HAL_ERROR
            elif got == name:
                return True

    def _control(self, command: int, seed: int = 0) -> dict:
        self._send("HIL_CTRL", {"Command": command, "Mode": self.mode, "Seed": seed})
        n = len(self.acks)
        deadline = time.monotonic() + self.reply_timeout_s
        while len(self.acks) == n or self.acks[-1]["AckedCommand"] != command:
            left = deadline - time.monotonic()
            if left <= 0 or not self._wait_for("HIL_ACK", left):
                raise SessionError(f"no HIL_ACK for command {command} within {self.reply_timeout_s} s")
        ack = self.acks[-1]
        if ack["AckResult"] != ACK_DONE:
            raise SessionError(f"plant refused HIL_CTRL command {command} (mode {ack['AckMode']})")
        return ack

    # -- the loop -------------------------------------------------------------------------
    def start(self, seed: int | None = None) -> None:
        """Check the plant's DBC (hello), reset the plant (with `seed`, if given) and start it;
        waits for the step-0 frames."""
        self.hello()
        if seed is not None:
            self._control(CMD_RESET, seed)
        self.hal.expected_echo = COUNTER_NONE  # the step-0 frames answer no command yet
        if self.vehicle_mode is not None:
            self._send_vehicle()   # the vehicle's first frame, read at tick 0
        self._control(CMD_START)
        if not self._wait_for("EHA_SENSOR_A", self.reply_timeout_s):
            raise SessionError(f"no EHA_SENSOR_A after start within {self.reply_timeout_s} s")

    def _firmware_tick(self) -> int:
        """The firmware's tick through the wire HAL, timed; a change of the fault word becomes a
        fault event of the record. Shared by the lockstep and the real-time sessions."""
        xcp = self.xcp
        if xcp is not None:
            xcp.begin_tick()  # no XCP command runs inside the tick
        try:
            t0 = time.perf_counter()
            fault = self.controller.tick(self.hal)
            self.firmware_s += time.perf_counter() - t0
        finally:
            if xcp is not None:
                xcp.end_tick(self.tick_index, self._xcp_timestamp_us())
        # the channels clipped since the last EHA_STATUS (its AdcClipped)
        self._clipped_since_status |= self.controller.adc_clipped
        mode = self.controller.drive_mode
        if mode != self._last_mode:
            self.mode_events.append({"tick": self.tick_index, "mode": int(mode), "from": self._last_mode})
            self._last_mode = int(mode)
        if fault != self._last_fault:
            self.fault_events.append(FaultEvent(self.tick_index, fault, self._last_fault))
            self._last_fault = fault
        live = self.live
        if live is not None:
            live.tick(self.tick_index, fault)
        return fault

    def _xcp_timestamp_us(self) -> int:
        """The DAQ timestamp of this tick: in lockstep the simulated time of its start, us."""
        return self.tick_index * CONTROL_PERIOD_US

    def _send_commands(self, k: int) -> int:
        """Period k's frames in one write: EHA_STATUS when due, then EHA_CMD from the HAL's
        outputs. Returns EHA_CMD's alive counter (what the plant echoes)."""
        ctl, hal = self.controller, self.hal
        with self.transport.batch():
            if self.vehicle_mode is not None and (k + 1) % self._vehicle_every == 0:
                self._send_vehicle()   # read at the next tick, as the plant's frame would be
            if k % STATUS_EVERY_TICKS == 0:
                self._send_status(k)
            counter = self._send("EHA_CMD", {
                "DigipotCode": hal.digipot_code, "GateA": int(hal.gate_a), "GateB": int(hal.gate_b),
                "EmState": int(ctl.em_state), "TickIndex": k & 0xFFFF})
            xcp_can = self.xcp_can
            if xcp_can is not None and xcp_can.limit_per_tick is None:
                xcp_can.send_queued()  # lockstep: this tick's DAQ packets, after its command
            return counter

    def tick(self) -> int:
        """One control period; returns the firmware's fault word."""
        hal = self.hal
        fault = self._firmware_tick()
        k = self.tick_index
        sent = False
        try:
            hal.expected_echo = self._send_commands(k)
            sent = True
            hal.next_tick()
            self.tick_index = k + 1
            if not self._wait_for("EHA_SENSOR_A", self.reply_timeout_s) and not hal.a_error:
                self.stats.reply_timeouts += 1
        except TransportClosedError as exc:
            hal.link_down = True
            self._link_failed(k, sent, "link", str(exc))
        except TransportError as exc:  # a device error without losing the link: this tick only
            self._link_failed(k, sent, "device", str(exc))
            hal.a_error = True
        return fault

    def _link_failed(self, k: int, sent: bool, kind: str, detail: str) -> None:
        if not sent:
            self.hal.next_tick()
            self.tick_index = k + 1
        if kind != "link" or not self._link_reported:
            self._link_reported = self._link_reported or kind == "link"
            self.fault_events.append(FaultEvent(k, self._last_fault, self._last_fault, source=kind, detail=detail))
        self.stats.error(kind, detail)

    def _send_status(self, k: int) -> None:
        ctl = self.controller
        force = float(ctl.force_cmd_n)
        f_sat = not -16384.0 <= force <= 16383.5
        # out-of-range values go out at the range limit *with their flag set*: the codec itself
        # stays strict, the session decides and says so in the frame
        clipped, self._clipped_since_status = self._clipped_since_status, 0
        self._send("EHA_STATUS", {"ForceSaturated": int(f_sat), "ActiveMode": int(ctl.drive_mode) & 0x3,
                                  "ModeFading": int(ctl.mode_fading) & 0x1, "FaultCode": int(ctl.fault) & 0xFF,
                                  "DesiredForce": min(max(force, -16384.0), 16383.5), "StatusTickIndex": k & 0xFFFF,
                                  "AdcClipped": clipped & 0x1F},
                   scaling=True)
        est = ctl.estimate
        values: dict = {}
        flags = 0
        spec = self.codec.spec("EHA_ESTIMATE")
        limits = {s.name: (s.minimum, s.maximum) for s in spec.signals}
        for i, name in enumerate(EST_SIGNALS):
            lo, hi = limits[name]
            v = float(est[i])
            if not lo <= v <= hi:  # also NaN
                flags |= 1 << i
                v = hi if v > hi else lo
            values[name] = v
        values["EstSaturated"] = flags
        self._send("EHA_ESTIMATE", values, scaling=True)

    def run(self, n_ticks: int, progress: Callable[[int], None] | None = None, progress_every: int = 1000,
            stop: StopRequest | None = None) -> None:
        """`n_ticks` periods, or fewer when `stop` is requested (checked at each period
        boundary; `stop_info` then says why and where)."""
        t0 = time.perf_counter()
        for _ in range(n_ticks):
            if stop is not None and stop.requested:
                self.stop_info = {"reason": stop.reason, "at_tick": self.tick_index}
                break
            self.tick()
            if progress is not None and self.tick_index % progress_every == 0:
                progress(self.tick_index)
        self.wall_s += time.perf_counter() - t0

    def peer_answering(self) -> bool:
        """Whether the plant (or rig) still answered at the end: the link is up and its fast
        sensor frame was fresh at the last tick."""
        return not self.hal.link_down and self.hal.check_a.fresh(self.hal.now)

    def send_safe_state(self) -> None:
        """One EHA_CMD with the firmware's safe outputs (both gates off, the digipot at the
        passive code): the last command a rig gets from a session that ends, however it ends.
        A link that is gone already is not an error here."""
        try:
            constants = getattr(self.controller, "constants", fw_constants)
            self._send("EHA_CMD", {"DigipotCode": int(constants.DIGIPOT_PASSIVE_CODE),
                                   "GateA": 0, "GateB": 0, "EmState": 0, "TickIndex": self.tick_index & 0xFFFF})
        except TransportError:
            pass

    def stop(self) -> None:
        """Ask the plant to stop (it answers and exits); a gone plant is not an error here."""
        try:
            self._control(CMD_STOP)
        except TransportError:  # SessionError (no answer) and a closed link included
            pass

    # -- record ---------------------------------------------------------------------------
    def metrics(self, control_period_s: float = 1e-3) -> dict:
        sim_s = self.tick_index * control_period_s
        return {
            "ticks": self.tick_index,
            "sim_time_s": sim_s,
            "wall_time_s": self.wall_s,
            "lockstep_realtime_factor": sim_s / self.wall_s if self.wall_s > 0 else 0.0,
            "firmware_us_per_tick": 1e6 * self.firmware_s / self.tick_index if self.tick_index else 0.0,
            "reply_timeouts": self.stats.reply_timeouts,
            "e2e_errors": self.stats.e2e_errors,
            "frame_errors": self.stats.frame_errors,
            "sensor_a_counter_errors": self.hal.check_a.errors,
            "sensor_b_counter_errors": self.hal.check_b.errors,
            "late_sensor_frames": self.hal.late_frames,
            "frames_tx": self.transport.stats.tx_frames,
            "frames_rx": self.transport.stats.rx_frames,
            "link_errors": dict(self.transport.stats.errors),
            "plant_diag": dict(self.stats.plant_diag),
            "frames_logged": self.log.frames_logged if self.log is not None else 0,
            "drive_mode": self.drive_mode_record(),
        }

    def drive_mode_record(self) -> dict:
        """The drive-mode input and what the firmware made of it."""
        ctl = self.controller
        return {"active": MODE_NAMES[int(ctl.drive_mode)], "switches": list(self.mode_events),
                "rejected_ticks": int(ctl.mode_rejects), "vehicle_frames": self.hal.vehicle_frames,
                "vehicle_counter_errors": self.hal.check_v.errors,
                "played_by": "controller" if self.vehicle_mode is not None else "peer",
                "peer_vehicle_frames_unused": self.peer_vehicle_frames}

    def record(self) -> dict:
        stop = self.stop_info or {"reason": "completed", "at_tick": self.tick_index}
        return {"mode": "lockstep", "metrics": self.metrics(), "stop": stop, "peer_identity": self.peer_identity,
                "peer_answering_at_end": self.peer_answering(),
                "fault_events": [e.to_dict() for e in self.fault_events],
                "last_errors": list(self.stats.last_errors)}
