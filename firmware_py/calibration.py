"""The calibration structure: the values a calibration engineer tunes, as the firmware holds them.

C: eha_cal_t (firmware_c/eha_controller.h), the same fields in the same order under the same
names, and the same byte layout (little-endian, every field 4-byte aligned), so the XCP
calibration segment (docs/xcp.md#calibration) is this structure byte for byte in both builds.

    ref = reference(constants)           # the reference page: the flash image, from the generated
                                         # constants (one per constants module, never written)
    work = ref.copy()                    # a working page in RAM (one per controller instance)
    work.em_discharge_at_v = f32(8.5)
    ctl.set_calibration(work)            # 0: the tick reads it from the next tick on; -1: refused
    check(work)                          # 0 when the firmware accepts the set, else -1

What is here and what stays a compile-time constant: the energy manager's thresholds, dead and
debounce ticks, the fault limits, the law's guard, the passive code, the estimator's bounds, the
ADC calibration per channel and the gain and Kalman tables by speed (each drive mode's regulator
table) are here; the hardware's physics (the generator's constants, the digipot's range, the
speed scale), the speed grid of the tables and the mode cross-fade stay constants of the build.
The selected drive mode is not here: it is an input (the vehicle frame sets it).

Scalars are float32-rounded Python floats or ints, arrays are array('f') / array('i') (C: float,
int32_t, uint8_t for the passive code).
"""

from __future__ import annotations

import math
import struct
from array import array

from firmware_py.hal import ADC_CHANNELS, ADC_MAX_COUNT, DIGIPOT_CODE_MAX, DIGIPOT_CODE_MIN

NX = 5        # estimator states
NY = 3        # measurements of the update
TICKS_MAX = 1_000_000   # every tick count the firmware accepts is at most this (its counters stay in int32)

_F32 = array("f", [0.0])


def f32(v: float) -> float:
    """v rounded to float32 (what a store into the structure keeps)."""
    _F32[0] = v
    return _F32[0]


def fields(bins: int, subsets: int, modes: int) -> tuple[tuple[str, str, int], ...]:
    """(name, struct code, element count) in the structure's order: 'f' float32, 'i' int32,
    'B' uint8 (followed by padding to the next 4-byte boundary)."""
    ch = ADC_CHANNELS
    return (
        ("em_charge_at_v", "f", 1), ("em_discharge_at_v", "f", 1), ("em_ov_cut_v", "f", 1),
        ("em_ov_recover_v", "f", 1), ("em_ov_hard_v", "f", 1),
        ("em_dead_ticks", "i", 1), ("em_debounce_ticks", "i", 1),
        ("fault_stale_ticks", "i", 1), ("fault_recover_ticks", "i", 1),
        ("v_guard_m_s", "f", 1), ("digipot_passive_code", "B", 1),
        ("est_max_residual_m", "f", 1), ("est_residual_ticks", "i", 1), ("est_limits", "f", NX),
        ("adc_zero_count", "f", ch), ("adc_unit_per_count", "f", ch),
        ("adc_valid_min", "i", ch), ("adc_valid_max", "i", ch),
        ("adc_clip_min", "i", ch), ("adc_clip_max", "i", ch), ("adc_stuck_ticks", "i", ch),
        ("gt_mode_k", "f", modes * bins * NX), ("gt_bd", "f", bins * NX), ("gt_ad", "f", bins * NX * NX),
        ("gt_nf", "f", bins * subsets * NX), ("gt_m", "f", bins * subsets * NX * NX),
        ("gt_l", "f", bins * subsets * NX * NY),
    )


def offsets(layout: tuple[tuple[str, str, int], ...]) -> tuple[dict[str, int], int]:
    """({name: byte offset}, size) of the structure with these fields."""
    at, out = 0, {}
    for name, code, n in layout:
        out[name] = at
        at = (at + struct.calcsize(f"<{n}{code}") + 3) // 4 * 4
    return out, at


class Calibration:
    """One page of the calibration structure (see the module text)."""

    def __init__(self, bins: int, subsets: int, modes: int) -> None:
        self.bins = bins
        self.subsets = subsets
        self.modes = modes
        self.layout = fields(bins, subsets, modes)
        self.offset, self.size = offsets(self.layout)
        for name, code, n in self.layout:
            if n == 1:
                setattr(self, name, 0.0 if code == "f" else 0)
            else:
                setattr(self, name, array(code, bytes(4 * n)))

    @classmethod
    def from_constants(cls, g) -> Calibration:
        """The page a generated constants module describes (float32 as the firmware stores it)."""
        cal = cls(int(g.GT_BINS), int(g.GT_SUBSETS), int(g.MODE_COUNT))
        for name, code, n in cal.layout:
            v = getattr(g, name.upper())
            if n == 1:
                setattr(cal, name, f32(float(v)) if code == "f" else int(v))
            else:
                if len(v) != n:
                    raise ValueError(f"generated {name.upper()} has {len(v)} values: the calibration structure "
                                     f"has {n}")
                setattr(cal, name, array(code, [float(x) for x in v] if code == "f" else [int(x) for x in v]))
        return cal

    def copy(self) -> Calibration:
        out = Calibration(self.bins, self.subsets, self.modes)
        for name, _code, n in self.layout:
            v = getattr(self, name)
            setattr(out, name, v if n == 1 else array(v.typecode, v))
        return out

    # -- bytes: the page as the C structure holds it ------------------------------------------
    def field_bytes(self, name: str) -> bytes:
        for n_, code, n in self.layout:
            if n_ == name:
                v = getattr(self, name)
                return struct.pack(f"<{n}{code}", *(v if n > 1 else (v,)))
        raise KeyError(name)

    def to_bytes(self) -> bytes:
        out = bytearray(self.size)
        for name, _code, _n in self.layout:
            b = self.field_bytes(name)
            out[self.offset[name]:self.offset[name] + len(b)] = b
        return bytes(out)

    def load(self, page: bytes | bytearray, names=None) -> None:
        """Read fields `names` (default: all) from `page`, a byte image of the structure."""
        if len(page) != self.size:
            raise ValueError(f"a calibration page has {self.size} bytes, got {len(page)}")
        for name, code, n in self.layout:
            if names is not None and name not in names:
                continue
            v = struct.unpack_from(f"<{n}{code}", page, self.offset[name])
            setattr(self, name, v[0] if n == 1 else array(code, v))


_REFERENCE: dict[int, tuple[object, Calibration]] = {}


def reference(g) -> Calibration:
    """The reference page of constants module `g`: one object per module, shared by every
    controller built from it (the flash image; never written)."""
    hit = _REFERENCE.get(id(g))
    if hit is None or hit[0] is not g:
        hit = (g, Calibration.from_constants(g))
        _REFERENCE[id(g)] = hit
    return hit[1]


def _finite(values) -> bool:
    # The sum of float32 values in binary64 cannot overflow (below 2^128 each, a few thousand of
    # them), so it is finite exactly when every value is. C: eha_set_cal's loop over the floats.
    return math.isfinite(sum(values))


def _ticks_ok(v: int, lo: int) -> bool:
    return lo <= v <= TICKS_MAX


def check(cal: Calibration) -> int:
    """0 when the firmware accepts `cal` as the set its tick reads, -1 when it refuses it (the
    same test as eha_set_cal). What it refuses: a non-finite float; thresholds out of order
    (charge < discharge < over-voltage cut <= the bank's rating, recover < cut); a dead time
    below 1 tick (the interlock needs one tick with both gates off) or a residual count below
    1, any other tick count below 0, or one above TICKS_MAX; a law guard or residual bound not
    above 0; a passive code outside the digipot; per ADC channel a valid band outside
    0..ADC_MAX_COUNT or empty (min < max), a clip count below -1 or above ADC_MAX_COUNT."""
    scalars = (cal.em_charge_at_v, cal.em_discharge_at_v, cal.em_ov_cut_v, cal.em_ov_recover_v,
               cal.em_ov_hard_v, cal.v_guard_m_s, cal.est_max_residual_m)
    if not _finite(scalars):
        return -1
    if not (_finite(cal.est_limits) and _finite(cal.adc_zero_count) and _finite(cal.adc_unit_per_count)
            and _finite(cal.gt_mode_k) and _finite(cal.gt_bd) and _finite(cal.gt_ad) and _finite(cal.gt_nf)
            and _finite(cal.gt_m) and _finite(cal.gt_l)):
        return -1
    if not (cal.em_charge_at_v < cal.em_discharge_at_v < cal.em_ov_cut_v <= cal.em_ov_hard_v
            and cal.em_ov_recover_v < cal.em_ov_cut_v):
        return -1
    if not (_ticks_ok(cal.em_dead_ticks, 1) and _ticks_ok(cal.em_debounce_ticks, 0)
            and _ticks_ok(cal.fault_stale_ticks, 0) and _ticks_ok(cal.fault_recover_ticks, 0)
            and _ticks_ok(cal.est_residual_ticks, 1)):
        return -1
    if not (cal.v_guard_m_s > 0.0 and cal.est_max_residual_m > 0.0
            and DIGIPOT_CODE_MIN <= cal.digipot_passive_code <= DIGIPOT_CODE_MAX):
        return -1
    for i in range(ADC_CHANNELS):
        if not (0 <= cal.adc_valid_min[i] < cal.adc_valid_max[i] <= ADC_MAX_COUNT
                and -1 <= cal.adc_clip_min[i] <= ADC_MAX_COUNT and 0 <= cal.adc_clip_max[i] <= ADC_MAX_COUNT
                and _ticks_ok(cal.adc_stuck_ticks[i], 0)):
            return -1
    return 0
