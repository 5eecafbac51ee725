"""The firmware tick in C99 (eha_controller.c, eha_controller.h, the generated eha_firmware.h)
and a ctypes binding of its shared library with the surface of firmware_py's Controller.

    from firmware_c import Controller          # the C build, built by `make c-lib`
    ctl = Controller(policy=0)                 # POLICY_LQG; 1 paper rule, 2 passive
    fault = ctl.tick(hal)                      # or ctl.step(adc_status, counts, speed_status, speed_raw
                                               #             [, mode_status, mode_raw])
    ctl.digipot_code, ctl.gate_a, ctl.gate_b, ctl.fault, ctl.em_state, ctl.force_cmd_n,
    ctl.speed_bin, ctl.estimate, ctl.drive_mode, ctl.mode_fading, ctl.mode_rejects
                                               # the outputs, read from the C struct
    ctl.reset()
    ctl.set_calibration(page)                  # a calibration page's bytes (eha_cal_t), None: the
                                               # reference page; 0, or -1 when refused
    ctl.calibration_bytes()                    # the page the tick reads

A session can hand either Controller to the same HAL. This package is standard library only
and imports nothing else of the project (it sits beside firmware_py, not above it).

Why ctypes: it is part of the standard library, so the binding installs nothing and needs no
compiler at import (the library is built once by make, with the strict flags, and the same
file is what the tests, the sanitizer replay and the coverage run exercise). cffi's API mode
would compile a CPython extension per interpreter, which ties the build to the Python headers
and adds a dependency; its ABI mode calls through libffi as ctypes does and gains nothing
here. One step is one foreign call with seven scalar arguments; the outputs are read in place
from the controller struct (its output block is declared below and checked against the
library's eha_layout() at load), so no copy is made per tick.

The library is looked up at $EHA_FIRMWARE_C_LIB, else firmware_c/build/libeha_fw.so; when it is
missing, LibraryMissingError says to run `make c-lib`.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
from array import array
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
BUILD_DIR = PACKAGE_DIR / "build"
LIBRARY_NAME = "libeha_fw.so"
LIBRARY_ENV = "EHA_FIRMWARE_C_LIB"
MAKE_TARGET = "make c-lib"

_NX = 5
_NCH = 5
_INT32_MIN = -(1 << 31)
_INT32_MAX = (1 << 31) - 1
_UNKNOWN_STATUS = -1     # any status other than HAL_OK / HAL_STALE reads as HAL_ERROR in both builds


class LibraryMissingError(RuntimeError):
    """The shared library of the C build is not there (or is not loadable)."""


class _Outputs(ctypes.Structure):
    """The output block at the start of eha_controller_t (eha_controller.h)."""

    _fields_ = [
        ("digipot_code", ctypes.c_uint8),
        ("gate_a", ctypes.c_uint8),
        ("gate_b", ctypes.c_uint8),
        ("em_state", ctypes.c_uint8),
        ("fault", ctypes.c_uint16),
        ("speed_bin", ctypes.c_uint16),
        ("force_cmd_n", ctypes.c_float),
        ("estimate", ctypes.c_float * _NX),
        ("adc_clipped", ctypes.c_uint8),
        ("drive_mode", ctypes.c_uint8),
        ("mode_fading", ctypes.c_uint8),
        ("mode_rejects", ctypes.c_uint16),
    ]


_LAYOUT_FIELDS = ("digipot_code", "gate_a", "gate_b", "em_state", "fault", "speed_bin", "force_cmd_n", "estimate",
                  "adc_clipped", "drive_mode", "mode_fading", "mode_rejects")
_HAL_STALE = 1           # the mode input's default: no news
_CAL_LAYOUT_N = 28       # EHA_CAL_LAYOUT_N
_MODE_BALANCED = 1


def library_path() -> Path:
    """Where the binding loads the library from."""
    env = os.environ.get(LIBRARY_ENV)
    return Path(env) if env else BUILD_DIR / LIBRARY_NAME


class _Library:
    """The loaded library, its prototypes and what it says about itself."""

    def __init__(self, path: Path) -> None:
        if not path.is_file():
            raise LibraryMissingError(f"{path}: the C build of the firmware is not there; run `{MAKE_TARGET}` "
                                 f"(needs gcc) or point {LIBRARY_ENV} at a build")
        try:
            lib = ctypes.CDLL(str(path))
        except OSError as exc:
            raise LibraryMissingError(f"{path}: cannot load it ({exc}); rebuild it with `{MAKE_TARGET}`") from None
        vp, i32, u16 = ctypes.c_void_p, ctypes.c_int32, ctypes.c_uint16
        lib.eha_init.argtypes = [vp, i32]
        lib.eha_init.restype = i32
        lib.eha_reset.argtypes = [vp]
        lib.eha_reset.restype = None
        lib.eha_step.argtypes = [vp, i32, vp, i32, u16, i32, ctypes.c_uint8]
        lib.eha_step.restype = u16
        lib.eha_internal_fault.argtypes = [vp]
        lib.eha_internal_fault.restype = None
        lib.eha_law.argtypes = [vp, ctypes.c_double, ctypes.c_double, ctypes.c_double]
        lib.eha_law.restype = i32
        lib.eha_layout.argtypes = [vp]
        lib.eha_layout.restype = None
        lib.eha_build_id.argtypes = []
        lib.eha_build_id.restype = ctypes.c_char_p
        lib.eha_cal_reference.argtypes = []
        lib.eha_cal_reference.restype = vp
        lib.eha_set_cal.argtypes = [vp, vp]
        lib.eha_set_cal.restype = i32
        lib.eha_cal_layout.argtypes = [vp]
        lib.eha_cal_layout.restype = None
        cal_layout = (ctypes.c_uint32 * _CAL_LAYOUT_N)()
        lib.eha_cal_layout(ctypes.addressof(cal_layout))
        #: sizeof(eha_cal_t) and the byte offset of each of its fields, in declaration order
        self.cal_size = int(cal_layout[0])
        self.cal_offsets = tuple(int(v) for v in cal_layout[1:])
        self.cal_reference = int(lib.eha_cal_reference())
        layout = (ctypes.c_uint32 * (1 + len(_LAYOUT_FIELDS)))()
        lib.eha_layout(ctypes.addressof(layout))
        want = [ctypes.sizeof(_Outputs)] + [getattr(_Outputs, f).offset for f in _LAYOUT_FIELDS]
        got = list(layout)
        if got[1:] != want[1:] or got[0] < want[0]:
            raise LibraryMissingError(f"{path}: its output layout {got} is not the binding's {want}; "
                                 f"rebuild it with `{MAKE_TARGET}`")
        self.lib = lib
        self.path = path
        self.size = got[0]
        self.build_id = lib.eha_build_id().decode("ascii")
        self.sha256 = hashlib.sha256(path.read_bytes()).hexdigest()


_loaded: dict[Path, _Library] = {}


def load_library(path: Path | None = None) -> _Library:
    """The library at `path` (default library_path()), loaded once per path."""
    p = (path or library_path()).resolve()
    lib = _loaded.get(p)
    if lib is None:
        lib = _loaded[p] = _Library(p)
    return lib


class Controller:
    """The C build's controller behind firmware_py.controller.Controller's surface.

    step() takes the C types' domain: integer statuses (any int; outside int32 it is an unknown
    status, which both builds read as HAL_ERROR), counts and speed in 0..65535 (the HAL buffers
    are uint16_t; a value outside raises ValueError, as no HAL can hand one over). Inputs that
    are not integers at all give FAULT_INTERNAL, as an exception inside the Python tick does.
    """

    def __init__(self, policy: int = 0, library: Path | None = None) -> None:
        lib = load_library(library)
        self.library = lib
        self._lib = lib.lib
        # double-aligned storage for the struct; the firmware allocates nothing itself
        self._mem = (ctypes.c_double * ((lib.size + 7) // 8))()
        self._c = ctypes.addressof(self._mem)
        self._out = _Outputs.from_buffer(self._mem)
        self.policy = int(policy)
        if not _INT32_MIN <= self.policy <= _INT32_MAX or self._lib.eha_init(self._c, self.policy) != 0:
            raise ValueError(f"policy must be POLICY_LQG (0), POLICY_PAPER_RULE (1) or POLICY_PASSIVE (2), "
                             f"got {policy!r}")
        self._step = self._lib.eha_step
        self._counts = array("H", bytes(2 * _NCH))
        self._counts_addr = self._counts.buffer_info()[0]
        # the HAL's buffers (firmware_py.hal.new_adc_buffer / new_speed_buffer)
        self.adc_counts = array("H", bytes(2 * _NCH))
        self._adc_counts_addr = self.adc_counts.buffer_info()[0]
        self.speed_buffer = array("H", bytes(2))
        self.mode_buffer = array("B", bytes(1))
        # Two working pages of the calibration structure, this instance's RAM: a new set is
        # written into the one the tick does not read, then eha_set_cal switches to it, so a
        # refused set leaves the page in use untouched.
        self._pages = [ctypes.create_string_buffer(lib.cal_size) for _ in range(2)]
        self._page_in_use = -1   # -1: the reference page (flash)

    # ------------------------------------------------------------------ calibration
    def set_calibration(self, page) -> int:
        """Point the tick at a calibration page (Controller.set_calibration, C: eha_set_cal):
        `page` is the byte image of eha_cal_t (or an object with to_bytes(), such as
        firmware_py.calibration.Calibration), None for the reference page. Returns 0, or -1
        when the firmware refuses the set (the tick keeps its page)."""
        if page is None:
            self._page_in_use = -1
            return self._lib.eha_set_cal(self._c, self.library.cal_reference)
        data = page.to_bytes() if hasattr(page, "to_bytes") else bytes(page)
        if len(data) != self.library.cal_size:
            return -1
        spare = 1 if self._page_in_use == 0 else 0
        buf = self._pages[spare]
        ctypes.memmove(buf, data, len(data))
        if self._lib.eha_set_cal(self._c, ctypes.addressof(buf)) != 0:
            return -1
        self._page_in_use = spare
        return 0

    def calibration_bytes(self) -> bytes:
        """The byte image of the calibration page the tick reads."""
        if self._page_in_use < 0:
            return ctypes.string_at(self.library.cal_reference, self.library.cal_size)
        return self._pages[self._page_in_use].raw

    # ------------------------------------------------------------------ entry points
    def reset(self) -> None:
        self._lib.eha_reset(self._c)

    def step(self, adc_status: int, counts, speed_status: int, speed_raw: int, mode_status: int = _HAL_STALE,
             mode_raw: int = _MODE_BALANCED) -> int:
        """One tick from the HAL's inputs (the mode input defaults to no news); returns the
        fault word."""
        try:
            a = int(adc_status)
            s = int(speed_status)
            r = int(speed_raw)
            ms = int(mode_status)
            mr = int(mode_raw)
            n0 = int(counts[0])
            n1 = int(counts[1])
            n2 = int(counts[2])
            n3 = int(counts[3])
            n4 = int(counts[4])
        except Exception:  # noqa: BLE001 - what the Python tick's top-level catch sees
            self._lib.eha_internal_fault(self._c)
            return self._out.fault
        if not (0 <= n0 <= 0xFFFF and 0 <= n1 <= 0xFFFF and 0 <= n2 <= 0xFFFF and 0 <= n3 <= 0xFFFF
                and 0 <= n4 <= 0xFFFF and 0 <= r <= 0xFFFF):
            raise ValueError(f"counts {[n0, n1, n2, n3, n4]} and speed {r} must be uint16 (0..65535)")
        if not 0 <= mr <= 0xFF:
            raise ValueError(f"mode {mr} must be uint8 (0..255)")
        if not _INT32_MIN <= a <= _INT32_MAX:
            a = _UNKNOWN_STATUS
        if not _INT32_MIN <= s <= _INT32_MAX:
            s = _UNKNOWN_STATUS
        if not _INT32_MIN <= ms <= _INT32_MAX:
            ms = _UNKNOWN_STATUS
        buf = self._counts
        buf[0] = n0
        buf[1] = n1
        buf[2] = n2
        buf[3] = n3
        buf[4] = n4
        return self._step(self._c, a, self._counts_addr, s, r, ms, mr)

    def tick(self, hal) -> int:
        """One control period against a Hal (firmware_py.hal): the reads, the C step, the writes.
        An exception out of the HAL gives FAULT_INTERNAL, as in the Python tick."""
        try:
            a = int(hal.read_adc(self.adc_counts))
            s = int(hal.read_speed(self.speed_buffer))
            m = int(hal.read_mode(self.mode_buffer))
            if not _INT32_MIN <= a <= _INT32_MAX:
                a = _UNKNOWN_STATUS
            if not _INT32_MIN <= s <= _INT32_MAX:
                s = _UNKNOWN_STATUS
            if not _INT32_MIN <= m <= _INT32_MAX:
                m = _UNKNOWN_STATUS
            self._step(self._c, a, self._adc_counts_addr, s, self.speed_buffer[0], m, self.mode_buffer[0])
        except Exception:  # noqa: BLE001 - the top-level catch of Controller.tick
            self._lib.eha_internal_fault(self._c)
        out = self._out
        hal.write_digipot(out.digipot_code)
        hal.set_gates(out.gate_a != 0, out.gate_b != 0)
        return out.fault

    def law(self, f_des: float, v_rel: float, x2_dot: float) -> int:
        """Steps 5 and 6 alone (Controller.law); ValueError where the Python law raises."""
        code = self._lib.eha_law(self._c, float(f_des), float(v_rel), float(x2_dot))
        if code < 0:
            raise ValueError(f"law({f_des!r}, {v_rel!r}, {x2_dot!r}): a non-finite intermediate")
        return code

    # ------------------------------------------------------------------ outputs
    @property
    def digipot_code(self) -> int:
        return self._out.digipot_code

    @property
    def gate_a(self) -> bool:
        return self._out.gate_a != 0

    @property
    def gate_b(self) -> bool:
        return self._out.gate_b != 0

    @property
    def fault(self) -> int:
        return self._out.fault

    @property
    def em_state(self) -> int:
        return self._out.em_state

    @property
    def force_cmd_n(self) -> float:
        return self._out.force_cmd_n

    @property
    def speed_bin(self) -> int:
        return self._out.speed_bin

    @property
    def adc_clipped(self) -> int:
        """CLIP_* bits: the channels that read their sensor's full-scale count this tick."""
        return self._out.adc_clipped

    @property
    def drive_mode(self) -> int:
        """MODE_*: the regulator table in use."""
        return self._out.drive_mode

    @property
    def mode_fading(self) -> int:
        """1 while a mode switch's cross-fade runs."""
        return self._out.mode_fading

    @property
    def mode_rejects(self) -> int:
        """Ticks whose mode input was unusable (saturating at 65535)."""
        return self._out.mode_rejects

    @property
    def estimate(self) -> array:
        """A copy of the 5 float32 states, as array('f') like firmware_py's."""
        return array("f", self._out.estimate)
