"""What the two ends of the wire agree on besides the frame layout (which is hil/eha.dbc's).

* The HIL_CTRL command and mode values, the HIL_ACK and HIL_HELLO_ACK result values. The DBC carries them as
  value tables (`VAL_ 16 Command ...`); they are named here once, and a test holds the two
  together.
* The plant process's command-line syntax that the controller side writes: plant-side faults
  `--fault NAME@START[-END]` (plant steps, END exclusive) and, for the vibration-table mode,
  `--segments F:A:D[,F:A:D...]` and `--effect NAME=VALUE`, in the wire's own terms (numbers
  and `SegmentSpec`; the effect names are the caller's): hil.plant.bench_mode turns them into
  the table's motion and the plant's effects, and no module of hil.wire imports plant_sim (an
  import contract).
* The drive modes of EHA_VEHICLE.DriveMode and the plant's `--drive-mode MODE[@STEP][,...]`
  schedule (the vehicle the plant side plays).
* The vibration-table mode's DAQ frame names, which `eha log2csv` reads by default.

Both hil.controller and hil.plant import this module; neither imports the other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from eha_common.errors import InputError

# HIL_CTRL.Command, HIL_CTRL.Mode, HIL_ACK.AckResult (the DBC's value tables)
CMD_NONE, CMD_RESET, CMD_START, CMD_STOP = 0, 1, 2, 3
MODE_LOCKSTEP, MODE_REALTIME = 0, 1
ACK_DONE, ACK_REFUSED = 0, 1
HELLO_MATCH, HELLO_MISMATCH = 0, 1   # HIL_HELLO_ACK.HelloResult

# One EHA_CMD per control period (its GenMsgCycleTime in hil/eha.dbc): the plant's step in
# lockstep and its clock in real time; the firmware's own period is firmware_py.constants'
CONTROL_PERIOD_S = 1e-3

# The vibration-table mode: one EHA_DAQ sample per EHA_CMD, this period apart in plant time;
# a command older than this many samples is stale on either end.
DAQ_PERIOD_S = 1e-3
DAQ_CMD_TIMEOUT_SAMPLES = 3


PLANT_FAULTS = ("frozen_sensor", "adc_range", "invalid_speed", "overvoltage", "serial_garbage")


class FaultSpecError(InputError):
    """A --fault argument that does not name a known fault or a valid step window."""


@dataclass(frozen=True)
class PlantFaultSpec:
    name: str
    start: int
    end: int | None  # exclusive; None = to the end of the run

    def active(self, step: int) -> bool:
        return step >= self.start and (self.end is None or step < self.end)

    def to_arg(self) -> str:
        return f"{self.name}@{self.start}" + (f"-{self.end}" if self.end is not None else "")


def parse_plant_fault(text: str) -> PlantFaultSpec:
    """NAME@START or NAME@START-END (plant steps)."""
    name, sep, window = text.partition("@")
    if name not in PLANT_FAULTS or not sep:
        raise FaultSpecError(f"--fault {text!r}: expected NAME@START[-END] with NAME one of {', '.join(PLANT_FAULTS)}")
    start_txt, dash, end_txt = window.partition("-")
    try:
        start = int(start_txt)
        end = int(end_txt) if dash else None
    except ValueError:
        raise FaultSpecError(f"--fault {text!r}: START and END must be integer plant steps") from None
    if start < 0 or (end is not None and end <= start):
        raise FaultSpecError(f"--fault {text!r}: expected 0 <= START < END")
    return PlantFaultSpec(name, start, end)


# EHA_VEHICLE.DriveMode (the DBC's value table; firmware_py.controller MODE_* hold the same numbers)
DRIVE_MODES = {"comfort": 0, "balanced": 1, "harvest": 2}
DRIVE_MODE_NOT_AVAILABLE = 15
DRIVE_MODE_MAX = 15          # the signal's 4 bits: 3..14 name no mode either
DRIVE_MODE_NONE = "none"     # in a schedule: the vehicle sends no frame (a lost or absent node)


class DriveModeSpecError(InputError):
    """A --drive-mode schedule the plant cannot play."""


def parse_drive_modes(text: str) -> tuple[tuple[int, int | None], ...]:
    """`MODE[@STEP][,MODE@STEP...]`: from plant step STEP (0 when left out) on, the vehicle frame
    says MODE: a name (comfort, balanced, harvest), a raw DriveMode value 0..15 (3..15 name no
    mode: what a faulty vehicle sends) or `none` (no frame at all). Returns (step, value or
    None) pairs in step order."""
    out: list[tuple[int, int | None]] = []
    for part in text.split(","):
        name, sep, at = part.strip().partition("@")
        try:
            step = int(at) if sep else 0
        except ValueError:
            step = -1
        if name in DRIVE_MODES:
            value: int | None = DRIVE_MODES[name]
        elif name == DRIVE_MODE_NONE:
            value = None
        elif name.isdigit() and int(name) <= DRIVE_MODE_MAX:
            value = int(name)
        else:
            raise DriveModeSpecError(f"--drive-mode {text!r}: {name!r} is not a mode: expected one of "
                                     f"{', '.join(DRIVE_MODES)}, {DRIVE_MODE_NONE} or a DriveMode value "
                                     f"0..{DRIVE_MODE_MAX}")
        if step < 0 or (out and step <= out[-1][0]):
            raise DriveModeSpecError(f"--drive-mode {text!r}: each @STEP must be a plant step >= 0, increasing")
        out.append((step, value))
    if out[0][0] != 0:
        out.insert(0, (0, DRIVE_MODES["balanced"]))
    return tuple(out)


def drive_mode_at(schedule: Sequence[tuple[int, int | None]], step: int) -> int | None:
    """The DriveMode a schedule sends at `step` (None: no frame)."""
    value = schedule[0][1]
    for start, v in schedule:
        if step >= start:
            value = v
    return value


DAQ = "EHA_DAQ"
DAQ_SIGNALS = ("DaqDisplacement", "DaqForce", "DaqCurrent")


#: the defaults of `eha log2csv` (tools/commands/log2csv.py) for a bench log of this wire
LOG2CSV_DEFAULTS = {"message": DAQ, "displacement": "DaqDisplacement", "force": "DaqForce",
                    "current": "DaqCurrent", "step": "DaqStep", "sample_period_s": DAQ_PERIOD_S}


class BenchArgumentError(InputError):
    """A bad bench-mode flag; the message names the flag and the value."""


@dataclass(frozen=True)
class SegmentSpec:
    """One sine segment of the vibration table as `--segments` gives it: a frequency, an
    amplitude and a whole number of periods (the plant side makes it a motion and checks it
    against the table's limits)."""
    frequency_hz: float
    amplitude_m: float
    cycles: int


def parse_segments(text: str) -> tuple[SegmentSpec, ...]:
    """`F:A:D,F:A:D` (Hz, m, s) -> sine segments; D must be a whole number of periods."""
    segments = []
    for i, part in enumerate(p.strip() for p in text.split(",")):
        fields = part.split(":")
        if len(fields) != 3:
            raise BenchArgumentError(f"--segments: segment {i} {part!r}: expected frequency_hz:amplitude_m:duration_s")
        try:
            f, a, d = (float(x) for x in fields)
        except ValueError:
            raise BenchArgumentError(f"--segments: segment {i} {part!r}: expected three numbers") from None
        if not all(math.isfinite(v) for v in (f, a, d)) or f <= 0 or d <= 0:
            raise BenchArgumentError(f"--segments: segment {i} {part!r}: expected finite frequency and duration > 0")
        cycles = f * d
        if abs(cycles - round(cycles)) > 1e-6 or round(cycles) < 1:
            raise BenchArgumentError(f"--segments: segment {i} {part!r}: duration {d:g} s is {cycles:g} periods of "
                                     f"{f:g} Hz; expected a whole number >= 1")
        segments.append(SegmentSpec(f, a, int(round(cycles))))
    return tuple(segments)


def parse_effects(items: Sequence[str], known: Sequence[str]) -> dict[str, float]:
    """`NAME=VALUE` items -> {name: value}, NAME one of `known` (the plant's effects; their
    sizes are checked where they become physics)."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise BenchArgumentError(f"--effect {item!r}: expected NAME=VALUE with NAME one of {', '.join(known)}")
        if name not in known:
            raise BenchArgumentError(f"--effect {item!r}: unknown effect {name!r}; expected one of {', '.join(known)}")
        if name in out:
            raise BenchArgumentError(f"--effect {item!r}: {name} given twice")
        try:
            out[name] = float(value)
        except ValueError:
            raise BenchArgumentError(f"--effect {item!r}: value {value!r} is not a number") from None
    return out
