"""CAN bus load of the HIL frame set, computed from the DBC.

Bits per classic CAN frame with worst-case bit stuffing (Davis, Burns, Bril, Lukkien,
"Controller Area Network (CAN) schedulability analysis: refuted, revisited and revised",
Real-Time Systems 35, 2007, eq. 4):

    bits = g + 8 n + 13 + floor((g + 8 n - 1) / 4)

with n data bytes and g = 34 stuffable control bits for an 11-bit id (54 for 29-bit): SOF, id,
RTR/SRR/IDE, r0, DLC and the 15-bit CRC are stuffed; the CRC delimiter, ACK slot and delimiter,
7-bit EOF and 3-bit intermission (the 13) are not. An 8-byte standard frame is 135 bits.

Cyclic messages count at their `GenMsgCycleTime`; event-driven messages (cycle 0: session
control) are listed but not counted, since they are sent only at session start and stop.

Two frame sets share the DBC: the road set (`mode="road"`, closed loop with the quarter car:
EHA_SENSOR_A/B carry the ADC samples) and the bench-test set (`mode="bench"`: the plant sends
EHA_DAQ instead of the sensor frames). A message of the other set is listed as not sent (cycle 0, in_set False).

`python -m hil.busload [--bitrate B] [--mode road|bench]` prints the table.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

from hil.wire.codec import FrameCodec

DEFAULT_BITRATE = 1_000_000
BUS_LOAD_TARGET_PCT = 40.0
MODES = ("road", "bench")
#: messages sent only in one frame set (everything else is sent in both)
ONLY_IN = {"EHA_SENSOR_A": "road", "EHA_SENSOR_B": "road", "EHA_DAQ": "bench"}


def frame_bits_worst_case(dlc: int, extended: bool = False) -> int:
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC 0..8 expected, got {dlc}")
    g = 54 if extended else 34
    return g + 8 * dlc + 13 + (g + 8 * dlc - 1) // 4


@dataclass(frozen=True)
class BusLoadRow:
    name: str
    frame_id: int
    dlc: int
    cycle_time_ms: int
    bits: int
    bits_per_s: float
    in_set: bool = True  # False: a message of the other frame set (listed, not sent)


@dataclass(frozen=True)
class BusLoad:
    bitrate: int
    rows: tuple[BusLoadRow, ...]

    @property
    def bits_per_s(self) -> float:
        return sum(r.bits_per_s for r in self.rows)

    @property
    def load_pct(self) -> float:
        return 100.0 * self.bits_per_s / self.bitrate

    def table(self) -> str:
        lines = [f"{'message':<14} {'id':>5} {'dlc':>3} {'cycle ms':>8} {'bits':>5} {'kbit/s':>8}"]
        for r in self.rows:
            cycle = str(r.cycle_time_ms) if r.cycle_time_ms else ("event" if r.in_set else "not sent")
            lines.append(f"{r.name:<14} 0x{r.frame_id:03X} {r.dlc:>3} {cycle:>8} {r.bits:>5} "
                         f"{r.bits_per_s / 1e3:>8.2f}")
        lines.append(f"bus load at {self.bitrate / 1e6:g} Mbit/s (worst-case stuffing): {self.load_pct:.2f} % "
                     f"(target <= {BUS_LOAD_TARGET_PCT:g} %)")
        return "\n".join(lines)


def bus_load(codec: FrameCodec | None = None, bitrate: int = DEFAULT_BITRATE, mode: str = "road") -> BusLoad:
    if mode not in MODES:
        raise ValueError(f"frame set must be one of {MODES}, got {mode!r}")
    codec = codec or FrameCodec()
    rows = []
    for spec in sorted(codec.specs, key=lambda s: s.frame_id):
        bits = frame_bits_worst_case(spec.length)
        in_set = ONLY_IN.get(spec.name, mode) == mode
        cycle = spec.cycle_time_ms if in_set else 0
        rate_hz = 1000.0 / cycle if cycle else 0.0
        rows.append(BusLoadRow(spec.name, spec.frame_id, spec.length, cycle, bits, bits * rate_hz, in_set))
    return BusLoad(bitrate, tuple(rows))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.busload", description=__doc__.splitlines()[0])
    ap.add_argument("--bitrate", type=int, default=DEFAULT_BITRATE)
    ap.add_argument("--mode", choices=MODES, default="road", help="frame set: road (closed loop) or bench (DAQ)")
    args = ap.parse_args(argv)
    print(bus_load(bitrate=args.bitrate, mode=args.mode).table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
