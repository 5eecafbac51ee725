"""Controller-side lockstep session: firmware_py's `Controller.tick(hal)` bound to a transport.

`WireHal` implements firmware_py.hal.Hal over the frames of hil/eha.dbc: the plant's sensor
frames fill the ADC and speed buffers, the firmware's outputs become the EHA_CMD frame.
`LockstepSession` runs the loop, one control period per round trip:

    tick k:  controller.tick(hal)                     reads the sensor frames of plant step k
             [EHA_STATUS, EHA_ESTIMATE every 10th tick]
             EHA_CMD(TickIndex = k)                   -> the plant applies it for one period
             wait for EHA_SENSOR_A of step k+1        (EHA_SENSOR_B / HIL_DIAG come before it)

Time in the session is the tick index (deterministic); the only wall clock is the reply
timeout. What the HAL returns (firmware_py/hal.py statuses):

* ADC: HAL_OK when this tick's EHA_SENSOR_A (the one whose CmdEcho is the counter of the
  command just sent: a late answer to an earlier command is data, but not this tick's)
  arrived and passed E2E and EHA_SENSOR_B (the
  supercap channel) is within its 10-tick schedule; HAL_STALE when EHA_SENSOR_A did not
  arrive this tick (late, lost) or EHA_SENSOR_B is late, the buffer keeping the last values;
  HAL_ERROR when this tick's frame failed E2E (CRC-8, repeated or skipped alive counter),
  or when either frame's data is older than its E2E timeout (3 ticks for A, 30 for B) or the
  link is down.
* speed (EHA_SENSOR_B, 100 Hz): HAL_OK while its last valid frame is within its 10-tick
  schedule (the firmware's 3-tick stale rule is meant for samples that are due each tick),
  HAL_STALE when late, HAL_ERROR past 30 ticks or on an E2E failure of that frame.

The firmware's fault manager takes it from there (safe state). A lost reply is waited for
`reply_timeout_s` (wall clock) and then the tick goes on with what the HAL has.

Every frame in both directions goes to the FrameLog; `record()` gives the session record.
"""

from __future__ import annotations

import hashlib
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import can

from eha_common.errors import InputError
from firmware_py import constants as fw_constants
from firmware_py.controller import POLICY_LQG, POLICY_PAPER_RULE, POLICY_PASSIVE, Controller
from firmware_py.hal import (
    ADC_CHANNELS,
    ADC_DEFLECTION,
    ADC_GEN_CURRENT,
    ADC_SPRUNG_ACC,
    ADC_SUPERCAP_V,
    ADC_UNSPRUNG_ACC,
    HAL_ERROR,
    HAL_OK,
    HAL_STALE,
)
from hil.host.stopping import StopRequest
from hil.transport import Transport, TransportClosedError, TransportError
from hil.wire.codec import FrameCodec, FrameCrcError, FrameError
from hil.wire.e2e import COUNTER_NONE, AliveCounters, E2EChecker, accepted
from hil.wire.log import FrameLog
from hil.wire.protocol import ACK_DONE, CMD_RESET, CMD_START, CMD_STOP, HELLO_MATCH, MODE_LOCKSTEP

SENSOR_A_TIMEOUT_TICKS = 3
SENSOR_B_TIMEOUT_TICKS = 30
STATUS_EVERY_TICKS = 10
# how long a session waits for HIL_HELLO_ACK before it records the peer as unchecked
HELLO_TIMEOUT_S = 1.0
MAX_DELTA_COUNTER = 2

EST_SIGNALS = ("EstDeflection", "EstSprungVel", "EstTyreDeflection", "EstUnsprungVel")


class SessionError(TransportError):
    """The session cannot go on (no answer to a control frame, link down at start)."""


class WireHal:
    """firmware_py.hal.Hal over the received frames (one instance per session)."""

    def __init__(self, codec: FrameCodec) -> None:
        self.codec = codec
        # one lost frame (already reported as that tick's stale/error) is tolerated by the
        # counter check; two in a row are a WRONG_SEQUENCE error once, then it resynchronises
        self.check_a = E2EChecker("EHA_SENSOR_A", timeout=SENSOR_A_TIMEOUT_TICKS, max_delta_counter=MAX_DELTA_COUNTER)
        self.check_b = E2EChecker("EHA_SENSOR_B", timeout=SENSOR_B_TIMEOUT_TICKS, max_delta_counter=MAX_DELTA_COUNTER)
        self.b_cycle = codec.spec("EHA_SENSOR_B").cycle_time_ms
        self.counts = array("H", bytes(2 * ADC_CHANNELS))
        self.speed_raw = 0
        self.plant_step = -1
        self.cmd_echo = COUNTER_NONE
        # counter of the EHA_CMD this step must answer (lockstep); None: any frame is new (real time)
        self.expected_echo: int | None = COUNTER_NONE
        self.late_frames = 0  # valid EHA_SENSOR_A answering an earlier command (after a timeout)
        self.now = 0  # tick index: the checkers' clock
        self.a_new = False  # a valid EHA_SENSOR_A arrived for this tick
        self.a_error = False  # this tick's EHA_SENSOR_A failed E2E
        self.b_error = False
        self.link_down = False
        # outputs of the last tick
        self.digipot_code = 255
        self.gate_a = False
        self.gate_b = False

    # -- frames in (called by the session) -------------------------------------------------
    def sensor_a(self, frame) -> None:
        status = self.check_a.check(frame.counter, self.now)
        if accepted(status):
            s = frame.signals
            c = self.counts
            c[ADC_SPRUNG_ACC] = s["AdcSprungAcc"]
            c[ADC_UNSPRUNG_ACC] = s["AdcUnsprungAcc"]
            c[ADC_DEFLECTION] = s["AdcDeflection"]
            c[ADC_GEN_CURRENT] = s["AdcGenCurrent"]
            self.cmd_echo = s["CmdEcho"]
            if self.expected_echo is None or self.cmd_echo == self.expected_echo:
                self.a_new = True
            else:
                self.late_frames += 1  # newer data than the buffer had, but not this step's
        else:
            self.a_error = True

    def sensor_b(self, frame) -> None:
        status = self.check_b.check(frame.counter, self.now)
        if accepted(status):
            s = frame.signals
            self.counts[ADC_SUPERCAP_V] = s["AdcSupercapV"]
            self.speed_raw = s["VehicleSpeed"]
            self.plant_step = s["PlantStep"]
            self.b_error = False
        else:
            self.b_error = True

    def crc_failed(self, name: str) -> None:
        if name == "EHA_SENSOR_A":
            self.check_a.crc_failed(self.now)
            self.a_error = True
        elif name == "EHA_SENSOR_B":
            self.check_b.crc_failed(self.now)
            self.b_error = True

    def next_tick(self) -> None:
        self.now += 1
        self.a_new = False
        self.a_error = False

    # -- the Hal protocol (called by the firmware) ------------------------------------------
    def _b_status(self) -> int:
        chk = self.check_b
        if self.link_down or self.b_error or not chk.fresh(self.now):
            return HAL_ERROR
        return HAL_OK if self.now - chk.last_ok_time <= self.b_cycle else HAL_STALE

    def read_adc(self, counts) -> int:
        if self.link_down or self.a_error or not self.check_a.fresh(self.now):
            return HAL_ERROR
        b = self._b_status()
        if b == HAL_ERROR:
            return HAL_ERROR
        src = self.counts
        for i in range(ADC_CHANNELS):
            counts[i] = src[i]
        return HAL_OK if self.a_new and b == HAL_OK else HAL_STALE

    def read_speed(self, speed) -> int:
        status = self._b_status()
        if status != HAL_ERROR:
            speed[0] = self.speed_raw
        return status

    def write_digipot(self, code: int) -> None:
        self.digipot_code = int(code)

    def set_gates(self, gate_a: bool, gate_b: bool) -> None:
        self.gate_a = bool(gate_a)
        self.gate_b = bool(gate_b)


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


class DbcMismatchError(InputError):
    """The plant (or rig) at the other end uses another DBC than this controller: refused,
    both hashes named (exit 2)."""


def firmware_build_id() -> str:
    """The firmware_py build: 16 hex digits of the SHA-256 over its sources and its generated
    constants (what a flashed image's build id stands for)."""
    root = Path(fw_constants.__file__).resolve().parent
    h = hashlib.sha256()
    for name in ("controller.py", "hal.py", "constants.py"):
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


def new_controller(build: str = "py", policy: int = 0):
    """The firmware of `build`: "py" (firmware_py, the model), "c" (firmware_c, the C99
    build through its ctypes binding) or "arm" (the Cortex-M4F image of the same C on QEMU,
    hil.controller.pil); all have the same surface behind the same HAL."""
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


class LockstepSession:
    """One controller against one plant over one transport, in lockstep.

    `controller` is a firmware_py Controller (anything with `tick(hal) -> fault` and the
    attributes `digipot_code, gate_a, gate_b, fault, em_state, force_cmd_n, estimate`)."""

    mode = MODE_LOCKSTEP  # the HIL_CTRL Mode this session asks the plant for

    def __init__(self, transport: Transport, controller, *, codec: FrameCodec | None = None,
                 log: FrameLog | None = None, reply_timeout_s: float = 2.0) -> None:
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
        c = self.codec
        self._ids = {s.frame_id: s.name for s in c.specs}
        self._handlers: dict[str, Callable] = {
            "EHA_SENSOR_A": self.hal.sensor_a,
            "EHA_SENSOR_B": self.hal.sensor_b,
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
            self.stats.error("frame", str(exc))
            return None
        handler = self._handlers.get(frame.name)
        if handler is not None:
            handler(frame)
        return frame.name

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
        self._control(CMD_START)
        if not self._wait_for("EHA_SENSOR_A", self.reply_timeout_s):
            raise SessionError(f"no EHA_SENSOR_A after start within {self.reply_timeout_s} s")

    def _firmware_tick(self) -> int:
        """The firmware's tick through the wire HAL, timed; a change of the fault word becomes a
        fault event of the record. Shared by the lockstep and the real-time sessions."""
        t0 = time.perf_counter()
        fault = self.controller.tick(self.hal)
        self.firmware_s += time.perf_counter() - t0
        # the channels clipped since the last EHA_STATUS (its AdcClipped)
        self._clipped_since_status |= self.controller.adc_clipped
        if fault != self._last_fault:
            self.fault_events.append(FaultEvent(self.tick_index, fault, self._last_fault))
            self._last_fault = fault
        live = self.live
        if live is not None:
            live.tick(self.tick_index, fault)
        return fault

    def _send_commands(self, k: int) -> int:
        """Period k's frames in one write: EHA_STATUS when due, then EHA_CMD from the HAL's
        outputs. Returns EHA_CMD's alive counter (what the plant echoes)."""
        ctl, hal = self.controller, self.hal
        with self.transport.batch():
            if k % STATUS_EVERY_TICKS == 0:
                self._send_status(k)
            return self._send("EHA_CMD", {
                "DigipotCode": hal.digipot_code, "GateA": int(hal.gate_a), "GateB": int(hal.gate_b),
                "EmState": int(ctl.em_state), "TickIndex": k & 0xFFFF})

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
        self._send("EHA_STATUS", {"ForceSaturated": int(f_sat), "FaultCode": int(ctl.fault) & 0xFF,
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
        }

    def record(self) -> dict:
        stop = self.stop_info or {"reason": "completed", "at_tick": self.tick_index}
        return {"mode": "lockstep", "metrics": self.metrics(), "stop": stop, "peer_identity": self.peer_identity,
                "peer_answering_at_end": self.peer_answering(),
                "fault_events": [e.to_dict() for e in self.fault_events],
                "last_errors": list(self.stats.last_errors)}
