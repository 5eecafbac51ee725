"""Processor in the loop: the firmware tick as the Cortex-M4F image runs it, on QEMU's
mps2-an386 board, behind the surface of firmware_py's Controller.

    from hil.controller.pil import PilController
    ctl = PilController(policy=0)          # boots firmware_c/build/pil/eha_pil.bin (`make pil`)
    ctl.step(adc_status, counts, speed_status, speed_raw, mode_status, mode_raw)   # one eha_step on the MCU
    ctl.tick(hal)                          # or against a Hal, as a session does
    ctl.digipot_code, ctl.fault, ...       # the output block the image sent back
    ctl.last_instructions                  # what that step cost on the target (below)

The session stays on the host: only the tick crosses to the target, over the board's UART
(QEMU's `-chardev socket` client to a listener of ours on 127.0.0.1), in the project's serial
framing, COBS(payload | CRC-16/CCITT-FALSE big-endian) 0x00 (hil.transport.seriallink). The
request and reply payloads are described in firmware_c/pil/pil_main.c; the step request's
inputs are PIL_INPUTS below, the reply's output block is decoded at the offsets the image's
own eha_layout() reports in its hello reply, with the types of PIL_OUTPUTS. Adding an input
to the tick is one line in PIL_INPUTS here and one in PIL_INPUTS of pil_main.c.

Instructions: QEMU runs with `-icount shift=0`, so its virtual clock advances 1 ns per
instruction; the image reads its 25 MHz timer before and after eha_step and reports the
timer ticks, 40 instructions each (so a count is good to 40 instructions). An emulator
counts instructions, not cycles: it models no pipeline, wait states or bus.

One QEMU process serves one image in one thread (`target_for`): a new PilController on it
is an eha_init of the image's one controller, so only the latest controller of a target may
be stepped; the processes end with the interpreter (or `close_targets`), stopped by their pid.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import select
import shlex
import shutil
import socket
import struct
import subprocess
import tempfile
import threading
import time
from array import array
from dataclasses import dataclass
from pathlib import Path

from eha_common.errors import InputError, TransportError
from firmware_py.controller import MODE_BALANCED
from firmware_py.hal import HAL_STALE
from hil.transport.seriallink import cobs_decode, cobs_encode, crc16

REPO = Path(__file__).resolve().parents[2]
IMAGE_ENV = "EHA_FIRMWARE_PIL_IMAGE"
DEFAULT_IMAGE = REPO / "firmware_c" / "build" / "pil" / "eha_pil.bin"
MAKE_TARGET = "make pil"
QEMU = "qemu-system-arm"
MACHINE = "mps2-an386"
ICOUNT_SHIFT = 0
PROTOCOL = 1

# The step request's inputs, in wire order: (name, struct code, count); eha_step's inputs.
PIL_INPUTS = (
    ("adc_status", "i", 1),
    ("counts", "H", 5),
    ("speed_status", "i", 1),
    ("speed_raw", "H", 1),
    ("mode_status", "i", 1),
    ("mode_raw", "B", 1),
)
# The output block's fields in eha_layout() order (after its first entry, the struct size),
# with their types: the image says where each one is.
PIL_OUTPUTS = (
    ("digipot_code", "B"),
    ("gate_a", "B"),
    ("gate_b", "B"),
    ("em_state", "B"),
    ("fault", "H"),
    ("speed_bin", "H"),
    ("force_cmd_n", "f"),
    ("estimate", "5f"),
    ("adc_clipped", "B"),
    ("drive_mode", "B"),
    ("mode_fading", "B"),
    ("mode_rejects", "H"),
)

_INPUT = struct.Struct("<" + "".join(f"{n}{code}" for _, code, n in PIL_INPUTS))
_INT32_MIN = -(1 << 31)
_INT32_MAX = (1 << 31) - 1
_UNKNOWN_STATUS = -1
_WINDOW = 128            # step requests in flight in a pipelined run
_ERRORS = {1: "bad COBS", 2: "bad CRC-16", 3: "unknown request", 4: "bad length", 5: "overlong frame",
           6: "step before init"}


class PilError(InputError):
    """The PIL target cannot run here: no image, no QEMU, an image of another protocol, or an
    emulator that does not come up."""


class PilLinkError(TransportError):
    """The running target stopped answering: the UART link lost, no reply in time, a crash
    report, a refused request or a broken reply frame."""


@dataclass(frozen=True)
class PilImage:
    """What a session record says about the image: where it is, its SHA-256 (the build id),
    the constants it was built from (eha_build_id) and how QEMU ran it."""

    path: Path
    sha256: str
    build_id: str
    qemu_command: str
    fpscr: int


def image_path() -> Path:
    env = os.environ.get(IMAGE_ENV)
    return Path(env) if env else DEFAULT_IMAGE


def qemu_command(image: Path, port: int, qemu: str = QEMU) -> list[str]:
    """The emulator's command line: the board, the instruction counter, the image as flash,
    UART 0 as a TCP client of 127.0.0.1:port (no Nagle: a reply's bytes go out as sent)."""
    return [qemu, "-M", MACHINE, "-nodefaults", "-nic", "none", "-display", "none",
            "-icount", f"shift={ICOUNT_SHIFT}", "-kernel", str(image),
            "-chardev", f"socket,id=uart0,host=127.0.0.1,port={port},server=off,nodelay=on",
            "-serial", "chardev:uart0"]


def missing_reason(image: Path | None = None) -> str | None:
    """Why a PIL target cannot start here, or None."""
    if shutil.which(QEMU) is None:
        return f"{QEMU} not installed (Debian package qemu-system-arm: .ci/install-debian test)"
    p = image or image_path()
    if not p.is_file():
        return f"{p}: the Cortex-M4F image is not there; run `{MAKE_TARGET}` (needs gcc-arm-none-eabi)"
    return None


class PilTarget:
    """One QEMU process running one image, and the UART link to it."""

    def __init__(self, image: Path | None = None, *, reply_timeout_s: float = 20.0) -> None:
        self.image_file = Path(image or image_path()).resolve()
        why = missing_reason(self.image_file)
        if why:
            raise PilError(why)
        self.reply_timeout_s = reply_timeout_s
        self._buf = bytearray()
        self._stderr = tempfile.TemporaryFile()
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            listener.bind(("127.0.0.1", 0))
            listener.listen(1)
            self.cmd = qemu_command(self.image_file, listener.getsockname()[1])
            self.proc = subprocess.Popen(self.cmd, stdin=subprocess.DEVNULL, stdout=self._stderr,
                                         stderr=self._stderr)
            self.sock = self._accept(listener)
        finally:
            listener.close()
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            self._hello()
        except Exception:
            self.close()
            raise

    # -- process and link ------------------------------------------------------------------
    def _accept(self, listener: socket.socket) -> socket.socket:
        deadline = time.monotonic() + 15.0
        while True:
            if self.proc.poll() is not None:
                raise PilError(f"{QEMU} exited ({self.proc.returncode}) before connecting its UART: "
                               f"{self._qemu_said()}")
            left = deadline - time.monotonic()
            if left <= 0:
                self.close()
                raise PilError(f"{QEMU} did not connect its UART to 127.0.0.1 within 15 s")
            if select.select([listener], [], [], min(left, 0.2))[0]:
                conn, _ = listener.accept()
                return conn

    def _qemu_said(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace").strip()[-500:]

    def close(self) -> None:
        """Stops the emulator (by its pid) and closes the link."""
        sock = getattr(self, "sock", None)
        if sock is not None:
            sock.close()
        proc = getattr(self, "proc", None)
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    # -- frames ----------------------------------------------------------------------------
    @staticmethod
    def frame(payload: bytes) -> bytes:
        return cobs_encode(payload + crc16(payload).to_bytes(2, "big")) + b"\x00"

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendall(data)
        except OSError as exc:
            raise PilLinkError(f"PIL target {self.image_file.name}: UART link lost ({exc}); "
                               f"{self._qemu_said()}") from None

    def receive(self, expect: str) -> bytes:
        """The next reply's payload, checked to be `expect`; PilLinkError on a timeout, a crash
        report, an error reply or a broken frame."""
        buf = self._buf
        deadline = time.monotonic() + self.reply_timeout_s
        while True:
            end = buf.find(0)
            if end >= 0:
                raw = bytes(buf[:end])
                del buf[:end + 1]
                if raw:
                    return self._check(raw, expect)
                continue
            left = deadline - time.monotonic()
            if left <= 0 or not self.alive:
                state = "exited" if not self.alive else f"no reply within {self.reply_timeout_s} s"
                raise PilLinkError(f"PIL target {self.image_file.name}: {state} waiting for '{expect}'; "
                               f"{self._qemu_said()}")
            if select.select([self.sock], [], [], min(left, 0.5))[0]:
                chunk = self.sock.recv(65536)
                if not chunk:
                    raise PilLinkError(f"PIL target {self.image_file.name}: the UART link closed; {self._qemu_said()}")
                buf += chunk

    def _check(self, raw: bytes, expect: str) -> bytes:
        try:
            body = cobs_decode(raw)
        except ValueError as exc:
            raise PilLinkError(f"PIL target: a reply frame with {exc}") from None
        if len(body) < 3 or crc16(body[:-2]) != int.from_bytes(body[-2:], "big"):
            raise PilLinkError(f"PIL target: a reply frame of {len(body)} bytes with a bad CRC-16")
        payload = body[:-2]
        kind = chr(payload[0])
        if kind == "x":
            what, cfsr, hfsr, mmfar, bfar = struct.unpack_from("<5I", payload, 1)
            raise PilLinkError(f"PIL target crashed ({'fault' if what else 'unexpected exception'}): CFSR 0x{cfsr:08X} "
                           f"HFSR 0x{hfsr:08X} MMFAR 0x{mmfar:08X} BFAR 0x{bfar:08X}")
        if kind == "e":
            raise PilLinkError(f"PIL target refused request {chr(payload[2])!r}: {_ERRORS.get(payload[1], payload[1])}")
        if kind != expect:
            raise PilLinkError(f"PIL target: reply {kind!r} where {expect!r} was expected")
        return payload[1:]

    def request(self, payload: bytes, expect: str) -> bytes:
        self.send(self.frame(payload))
        return self.receive(expect)

    def _hello(self) -> None:
        r = self.request(b"H", "h")
        n_layout = 1 + len(PIL_OUTPUTS)
        fixed = struct.unpack_from(f"<3I{n_layout}I4I", r)
        protocol, in_bytes, self.output_bytes = fixed[:3]
        layout = fixed[3:3 + n_layout]
        self.fpscr, self.timer_hz, self.timer_overhead, self.stack_bytes = fixed[3 + n_layout:]
        self.c_build_id = r[4 * len(fixed):].decode("ascii", errors="replace")
        if protocol != PROTOCOL:
            raise PilError(f"{self.image_file}: PIL protocol {protocol}, this host speaks {PROTOCOL}; "
                           f"rebuild it with `{MAKE_TARGET}`")
        if in_bytes != _INPUT.size:
            raise PilError(f"{self.image_file}: the image takes {in_bytes} input bytes per step, PIL_INPUTS "
                           f"{_INPUT.size}; rebuild it with `{MAKE_TARGET}`")
        self._fields = [(name, layout[1 + i], struct.Struct("<" + code)) for i, (name, code) in enumerate(PIL_OUTPUTS)]
        for name, off, st in self._fields:
            if off + st.size > self.output_bytes:
                raise PilError(f"{self.image_file}: output {name} at {off} outside the {self.output_bytes}-byte block")
        self.sha256 = hashlib.sha256(self.image_file.read_bytes()).hexdigest()
        self.image = PilImage(self.image_file, self.sha256, self.c_build_id, shlex.join(self.cmd), self.fpscr)

    def decode_outputs(self, block: bytes) -> dict:
        out = {}
        for name, off, st in self._fields:
            v = st.unpack_from(block, off)
            out[name] = v if len(v) > 1 else v[0]
        return out

    def instructions(self, timer_ticks: int) -> int:
        """Instructions in `timer_ticks` of the virtual clock (1 ns each, 2**shift ns apart)."""
        return round(timer_ticks * 1e9 / self.timer_hz) >> ICOUNT_SHIFT


_targets = threading.local()


def target_for(image: Path | None = None) -> PilTarget:
    """The running target of `image` in this thread, started on first use (or again after it died)."""
    path = Path(image or image_path()).resolve()
    cache = getattr(_targets, "by_image", None)
    if cache is None:
        cache = _targets.by_image = {}
    t = cache.get(path)
    if t is None or not t.alive:
        t = cache[path] = PilTarget(path)
        _all.append(t)
    return t


_all: list[PilTarget] = []


def close_targets() -> None:
    """Stops every emulator this process started."""
    while _all:
        _all.pop().close()


atexit.register(close_targets)


class PilController:
    """firmware_py.controller.Controller's surface with the tick on the emulated MCU.

    step() takes the C types' domain as firmware_c.Controller does; each step records what it
    cost on the target: `last_instructions` and, with `measure_stack(True)`, `last_stack_bytes`."""

    def __init__(self, policy: int = 0, image: Path | None = None, target: PilTarget | None = None) -> None:
        self.target = target or target_for(image)
        self.image = self.target.image
        self.policy = int(policy)
        if not _INT32_MIN <= self.policy <= _INT32_MAX:
            raise ValueError(f"policy must be POLICY_LQG (0), POLICY_PAPER_RULE (1) or POLICY_PASSIVE (2), "
                             f"got {policy!r}")
        r = self.target.request(b"I" + struct.pack("<i", self.policy), "i")
        if struct.unpack_from("<i", r)[0] != 0:
            raise ValueError(f"policy must be POLICY_LQG (0), POLICY_PAPER_RULE (1) or POLICY_PASSIVE (2), "
                             f"got {policy!r}")
        self._set(r[4:])
        self.last_instructions = 0
        self.last_stack_bytes = 0
        # the HAL's buffers (firmware_py.hal.new_adc_buffer / new_speed_buffer)
        self.adc_counts = array("H", bytes(10))
        self.speed_buffer = array("H", bytes(2))
        self.mode_buffer = array("B", bytes(1))

    def _set(self, block: bytes) -> None:
        o = self.target.decode_outputs(block)
        self.digipot_code = o["digipot_code"]
        self._gate_a = o["gate_a"]
        self._gate_b = o["gate_b"]
        self.em_state = o["em_state"]
        self.fault = o["fault"]
        self.speed_bin = o["speed_bin"]
        self.force_cmd_n = o["force_cmd_n"]
        self._estimate = o["estimate"]
        self.adc_clipped = o["adc_clipped"]
        self.drive_mode = o["drive_mode"]
        self.mode_fading = o["mode_fading"]
        self.mode_rejects = o["mode_rejects"]

    @property
    def gate_a(self) -> bool:
        return self._gate_a != 0

    @property
    def gate_b(self) -> bool:
        return self._gate_b != 0

    @property
    def estimate(self) -> array:
        """A copy of the 5 float32 states, as array('f') like firmware_py's."""
        return array("f", self._estimate)

    # -- requests --------------------------------------------------------------------------
    def reset(self) -> None:
        self._set(self.target.request(b"R", "r"))

    def internal_fault(self) -> int:
        self._set(self.target.request(b"F", "f"))
        return self.fault

    def measure_stack(self, on: bool) -> None:
        self.target.request(b"M" + bytes([1 if on else 0]), "m")

    @staticmethod
    def encode_step(*inputs) -> bytes:
        """The step request of one tick's inputs, in PIL_INPUTS order. Outside the C types: an
        unsigned field raises ValueError (no HAL can deliver it, as in firmware_c); a signed
        one (a status) becomes the unknown status -1, which the tick reads as HAL_ERROR."""
        flat: list[int] = []
        for (name, code, n), v in zip(PIL_INPUTS, inputs, strict=True):
            vals = [int(v[i]) for i in range(n)] if n > 1 else [int(v)]
            for x in vals:
                if code == "H" and not 0 <= x <= 0xFFFF:
                    raise ValueError(f"{name} {vals} must be uint16 (0..65535)")
                if code == "B" and not 0 <= x <= 0xFF:
                    raise ValueError(f"{name} {vals} must be uint8 (0..255)")
                if code == "i" and not _INT32_MIN <= x <= _INT32_MAX:
                    x = _UNKNOWN_STATUS
                flat.append(x)
        return PilTarget.frame(b"S" + _INPUT.pack(*flat))

    def _stepped(self, r: bytes) -> int:
        ticks, self.last_stack_bytes = struct.unpack_from("<2I", r)
        self.last_instructions = self.target.instructions(ticks)
        self._set(r[8:])
        return self.fault

    def step(self, adc_status: int, counts, speed_status: int, speed_raw: int, mode_status: int = HAL_STALE,
             mode_raw: int = MODE_BALANCED) -> int:
        """One tick from the HAL's inputs (the mode input defaults to no news); returns the fault
        word."""
        try:
            frame = self.encode_step(adc_status, counts, speed_status, speed_raw, mode_status, mode_raw)
        except ValueError:
            raise
        except Exception:  # noqa: BLE001 - what the Python tick's top-level catch sees
            return self.internal_fault()
        self.target.send(frame)
        return self._stepped(self.target.receive("s"))

    def run(self, ticks, on_tick) -> None:
        """Steps through `ticks` (adc_status, counts, speed_status, speed_raw, mode_status,
        mode_raw, reset) with up to
        a window of requests in flight; on_tick(k, self) after each step (the outputs of tick k)."""
        t = self.target
        pending: list[bool] = []      # per request in flight: is it a reset
        try:
            self._run(ticks, on_tick, t, pending)
        except BaseException:
            # the replies still in flight would answer the next request: read them, or give the
            # target up when the link itself failed
            try:
                while pending:
                    t.receive("r" if pending.pop(0) else "s")
            except PilLinkError:
                t.close()
            raise

    def _run(self, ticks, on_tick, t: PilTarget, pending: list[bool]) -> None:
        k = 0
        it = iter(ticks)
        done = False
        while not done or pending:
            frames = []
            while not done and len(pending) < _WINDOW:
                item = next(it, None)
                if item is None:
                    done = True
                    break
                *inputs, reset = item
                if reset:
                    frames.append(PilTarget.frame(b"R"))
                    pending.append(True)
                frames.append(self.encode_step(*inputs))
                pending.append(False)
            if frames:
                t.send(b"".join(frames))
            while pending:
                if pending.pop(0):
                    self._set(t.receive("r"))
                    continue
                self._stepped(t.receive("s"))
                on_tick(k, self)
                k += 1
                if not done and len(pending) < _WINDOW // 2:
                    break

    def tick(self, hal) -> int:
        """One control period against a Hal: the reads, the step on the target, the writes. An
        exception out of the HAL gives FAULT_INTERNAL, as in the Python tick."""
        try:
            a = int(hal.read_adc(self.adc_counts))
            s = int(hal.read_speed(self.speed_buffer))
            m = int(hal.read_mode(self.mode_buffer))
            frame = self.encode_step(a, self.adc_counts, s, self.speed_buffer[0], m, self.mode_buffer[0])
        except Exception:  # noqa: BLE001 - the top-level catch of Controller.tick
            self.internal_fault()
        else:
            self.target.send(frame)
            self._stepped(self.target.receive("s"))
        hal.write_digipot(self.digipot_code)
        hal.set_gates(self.gate_a, self.gate_b)
        return self.fault

    def law(self, f_des: float, v_rel: float, x2_dot: float) -> int:
        """Steps 5 and 6 alone on the target; ValueError where the Python law raises."""
        r = self.target.request(b"L" + struct.pack("<3d", float(f_des), float(v_rel), float(x2_dot)), "l")
        code = struct.unpack_from("<i", r)[0]
        self._set(r[4:])
        if code < 0:
            raise ValueError(f"law({f_des!r}, {v_rel!r}, {x2_dot!r}): a non-finite intermediate")
        return code
