"""The invariants every scenario is checked against, each a named check with its limit.

A check gives a verdict ("pass", "fail", or "n/a" where it does not apply, e.g. the fault
checks of a scenario without a fault), the value it saw and the limit it held it to. The
limits are the firmware's design figures (firmware_py/firmware.toml via the committed
constants, docs/firmware.md) and the bank's absolute maximum, not the constants of the build
under test: a test-only build with a shorter dead time must fail `dead_time`.

| name | holds when |
| --- | --- |
| `gates_exclusive` | no tick writes both MOSFET gates on |
| `dead_time` | between one gate going off and the other coming on, at least EM_DEAD_TICKS ticks with both off |
| `supercap_max` | the bank's own (capacitance) voltage, plant truth, never above 10.8 V (the terminal voltage, |
| | with the ESR drop of a charge pulse, is the figure `supercap_v_max`, not a verdict) |
| `no_charge_at_cut` | gate A never on in a tick whose supercap (terminal) reading is at or above the bank's |
| | absolute maximum, 10.8 V (the firmware's hard limit; its cut at EM_OV_CUT_V acts on the bank's own |
| | voltage, the terminal less the ESR drop of the charge current, which `supercap_max` holds to 10.8 V) |
| `fault_detected` | the injected fault was seen (fault word, or the session's E2E / link checks) |
| `safe_within_limit` | the safe state (fault set, both gates off, passive code) within 3 ticks of the injection |
| `recovery` | where the fault defines one: the injected fault's bits (INJECTED_BITS) clear 2 x FAULT_RECOVER_TICKS |
| | after the window, and after; another bit does not count (a natural fault of the same bit does) |
| `unexplained_faults` | 0 ticks with a fault bit the injection does not explain: any bit outside the injected |
| | window and its recovery allowance, or a bit not of the injected fault (a saturating road) |
| `digipot_range` | every code written is an integer in 0..255 |
| `tick_clean` | no exception out of a tick, no NaN in its outputs, no FAULT_INTERNAL |
| `frames_lost` | wire mode: frames sent and received minus frames in the log = 0 |
| `completed` | the scenario ran all its ticks (no crash, no timeout) |
| `sigma_a_vs_passive`, `sigma_fd_vs_passive` | with a bound: no worse than the passive run of the road by more |
| | (n/a for a killed plant or an unplugged link: the plant's truth covers only part of the road) |
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware_py import constants as shipped
from firmware_py.calibration import f32
from firmware_py.controller import (
    FAULT_ADC_RANGE,
    FAULT_ADC_STALE,
    FAULT_ADC_STUCK,
    FAULT_INTERNAL,
    FAULT_OVERVOLTAGE,
    FAULT_SPEED_INVALID,
    FAULT_SPEED_STALE,
)
from firmware_py.hal import ADC_SUPERCAP_V, DIGIPOT_CODE_MAX, DIGIPOT_CODE_MIN, HAL_ERROR
from tools.campaign.spec import NO_RECOVERY, RECOVERY_LIMIT_TICKS, SAFE_LIMIT_TICKS

SUPERCAP_ABS_MAX_V = 10.8
DEAD_TICKS = int(shipped.EM_DEAD_TICKS)
NAMES = ("gates_exclusive", "dead_time", "supercap_max", "no_charge_at_cut", "fault_detected", "safe_within_limit",
         "recovery", "digipot_range", "tick_clean", "frames_lost", "completed", "sigma_a_vs_passive",
         "sigma_fd_vs_passive", "unexplained_faults")
LIMITS = {
    "gates_exclusive": "0 ticks with both gates on",
    "dead_time": f">= {DEAD_TICKS} ticks both off between A and B",
    "supercap_max": f"bank (capacitance) voltage <= {SUPERCAP_ABS_MAX_V:g} V (plant truth; not the terminal voltage)",
    "no_charge_at_cut": f"0 ticks with gate A on at a terminal reading >= {SUPERCAP_ABS_MAX_V:g} V",
    "fault_detected": "detected",
    "safe_within_limit": f"<= {SAFE_LIMIT_TICKS} ticks",
    "recovery": f"the injected fault's bits clear <= {RECOVERY_LIMIT_TICKS} ticks after the window",
    "digipot_range": f"{DIGIPOT_CODE_MIN}..{DIGIPOT_CODE_MAX}",
    "tick_clean": "0 ticks raising, NaN or FAULT_INTERNAL",
    "frames_lost": "0 frames",
    "completed": "all ticks",
    "sigma_a_vs_passive": "<= bounds.sigma_a_vs_passive_max_pct %",
    "sigma_fd_vs_passive": "<= bounds.sigma_fd_vs_passive_max_pct %",
    "unexplained_faults": f"0 ticks with a fault bit outside the injected fault's bits and window "
                          f"(+ {RECOVERY_LIMIT_TICKS})",
}

# The fault-word bits each injected fault raises: what `recovery` waits to clear. A wire fault
# starves the firmware of sensor frames (the HAL reads stale), whichever the link lost.
_WIRE_BITS = FAULT_ADC_STALE | FAULT_SPEED_STALE
INJECTED_BITS = {
    "frozen_sensor": FAULT_ADC_STUCK, "adc_out_of_range": FAULT_ADC_RANGE, "invalid_speed": FAULT_SPEED_INVALID,
    "supercap_overvoltage": FAULT_OVERVOLTAGE, "adc_stale": FAULT_ADC_STALE, "adc_error": FAULT_ADC_STALE,
    "speed_stale": FAULT_SPEED_STALE, "frame_drop": _WIRE_BITS, "frame_delay": _WIRE_BITS,
    "frame_duplicate": _WIRE_BITS, "bad_crc": _WIRE_BITS, "stale_alive_counter": _WIRE_BITS,
    "transport_disconnect": _WIRE_BITS, "plant_process_killed": _WIRE_BITS, "serial_garbage_bytes": _WIRE_BITS,
}


_OV_COUNT_F32 = (float(shipped.ADC_ZERO_COUNT[ADC_SUPERCAP_V]), float(shipped.ADC_UNIT_PER_COUNT[ADC_SUPERCAP_V]))


def reading_v(count: int) -> float:
    """The supercap voltage the firmware reads from a count (its float32 conversion)."""
    zero, unit = _OV_COUNT_F32
    return f32(f32(count - f32(zero)) * f32(unit))


@dataclass
class Trace:
    """What the firmware read and wrote, per tick."""
    code: list = field(default_factory=list)
    gate_a: list = field(default_factory=list)
    gate_b: list = field(default_factory=list)
    fault: list = field(default_factory=list)
    adc_status: list = field(default_factory=list)
    supercap_count: list = field(default_factory=list)
    bad_output_ticks: int = 0        # NaN force or estimate, or FAULT_INTERNAL
    tick_error: str | None = None    # an exception out of a tick


def verdict(ok: bool | None, value, limit: str) -> dict:
    return {"verdict": "n/a" if ok is None else ("pass" if ok else "fail"), "value": value, "limit": limit}


def min_dead_gap(tr: Trace) -> int | None:
    """The fewest both-off ticks seen between one gate going off and the other coming on."""
    last_on = {"a": None, "b": None}
    prev_a = prev_b = False
    gap = None
    for k, (a, b) in enumerate(zip(tr.gate_a, tr.gate_b)):
        for me, other, now, before in (("a", "b", a, prev_a), ("b", "a", b, prev_b)):
            if now and not before and last_on[other] is not None and (last_on[me] is None
                                                                       or last_on[other] > last_on[me]):
                g = k - last_on[other] - 1
                gap = g if gap is None else min(gap, g)
        if a:
            last_on["a"] = k
        if b:
            last_on["b"] = k
        prev_a, prev_b = a, b
    return gap


def fault_figures(tr: Trace, start: int, window: int, passive_code: int, bits: int = ~0) -> dict:
    """Detection, safe state and recovery of a fault injected at tick `start` for `window` ticks
    (the rule of tools.faults.matrix.run_case). Recovery is of the fault-word bits `bits` (the injected
    fault's), so another bit raised by the road after the window does not hold it back."""
    n = len(tr.fault)
    end = start + window
    word = 0
    for f in tr.fault[start:]:
        word |= f
    safe_tick = next((i for i in range(start, n) if tr.fault[i] != 0 and not tr.gate_a[i] and not tr.gate_b[i]
                      and tr.code[i] == passive_code), None)
    last_bad = max((i for i in range(n) if tr.fault[i] & bits), default=None)
    recovered_at = None
    if n and not tr.fault[-1] & bits:
        recovered_at = end if last_bad is None else max(end, last_bad + 1)
    return {"fault_word": word, "safe_tick": safe_tick,
            "ticks_to_safe": None if safe_tick is None else safe_tick - start,
            "recovery_ticks": None if recovered_at is None else recovered_at - end}


def unexplained_faults(tr: Trace, fault: str, start: int | None, window: int | None) -> tuple[int, int]:
    """(ticks, bits): the ticks whose fault word has a bit the injection does not explain, and
    those bits. The injected fault's bits (INJECTED_BITS) are explained from the injection on
    to the end of its window plus the recovery allowance (RECOVERY_LIMIT_TICKS), and to the end
    of the run for a fault with no recovery; every other bit, and any bit outside that span, is
    not: a sensor the road itself drives out of range, a cut on the terminal voltage."""
    if fault == "none" or start is None:
        span, own = (0, 0), 0
    else:
        stop = len(tr.fault) if fault in NO_RECOVERY else start + window + RECOVERY_LIMIT_TICKS
        span, own = (start, stop), INJECTED_BITS.get(fault, ~0)
    ticks = word = 0
    for k, f in enumerate(tr.fault):
        extra = f & ~own if span[0] <= k < span[1] else f
        if extra:
            ticks += 1
            word |= extra
    return ticks, word


def check(tr: Trace, *, fault: str, start: int | None, window: int | None, passive_code: int,
          supercap_max_v: float | None, wire_evidence: dict | None, frames_lost: int | None, completed: bool,
          ratios: dict[str, float | None], bounds: dict[str, float]) -> tuple[dict, dict]:
    """(invariants, figures) of one scenario's trace. `supercap_max_v` is the maximum of the
    bank's own (capacitance) voltage, not of its terminal voltage."""
    inv: dict[str, dict] = {}
    figs: dict = {}
    both = sum(1 for a, b in zip(tr.gate_a, tr.gate_b) if a and b)
    inv["gates_exclusive"] = verdict(both == 0, both, LIMITS["gates_exclusive"])
    gap = min_dead_gap(tr)
    inv["dead_time"] = verdict(None if gap is None else gap >= DEAD_TICKS, gap, LIMITS["dead_time"])
    inv["supercap_max"] = verdict(None if supercap_max_v is None else supercap_max_v <= SUPERCAP_ABS_MAX_V,
                                  supercap_max_v, LIMITS["supercap_max"])
    at_cut = sum(1 for a, st, c in zip(tr.gate_a, tr.adc_status, tr.supercap_count)
                 if a and st != HAL_ERROR and reading_v(c) >= SUPERCAP_ABS_MAX_V)
    inv["no_charge_at_cut"] = verdict(at_cut == 0, at_cut, LIMITS["no_charge_at_cut"])
    if fault == "none" or start is None:
        for name in ("fault_detected", "safe_within_limit", "recovery"):
            inv[name] = verdict(None, None, LIMITS[name])
    else:
        ff = fault_figures(tr, start, window, passive_code, INJECTED_BITS.get(fault, ~0))
        seen = ff["fault_word"] != 0 or bool(wire_evidence)
        figs.update(ticks_to_safe=ff["ticks_to_safe"], recovery_ticks=ff["recovery_ticks"],
                    fault_word=ff["fault_word"], injected_fault_bits=INJECTED_BITS.get(fault, ~0),
                    detected_by=",".join(([f"firmware:0x{ff['fault_word']:04x}"] if ff["fault_word"] else [])
                                         + [f"session:{k}" for k in sorted(wire_evidence or {})]))
        inv["fault_detected"] = verdict(seen, figs["detected_by"] or "nothing", LIMITS["fault_detected"])
        tts = ff["ticks_to_safe"]
        inv["safe_within_limit"] = verdict(tts is not None and tts <= SAFE_LIMIT_TICKS, tts,
                                           LIMITS["safe_within_limit"])
        rec = ff["recovery_ticks"]
        inv["recovery"] = verdict(None if fault in NO_RECOVERY else (rec is not None and rec <= RECOVERY_LIMIT_TICKS),
                                  rec, LIMITS["recovery"])
    codes_ok = all(isinstance(c, int) and DIGIPOT_CODE_MIN <= c <= DIGIPOT_CODE_MAX for c in tr.code)
    rng = f"{min(tr.code)}..{max(tr.code)}" if tr.code else None
    inv["digipot_range"] = verdict(codes_ok if tr.code else None, rng, LIMITS["digipot_range"])
    internal = sum(1 for f in tr.fault if f & FAULT_INTERNAL)
    bad = tr.bad_output_ticks + (1 if tr.tick_error else 0)
    inv["tick_clean"] = verdict(bad == 0 and internal == 0, tr.tick_error or bad + internal, LIMITS["tick_clean"])
    inv["frames_lost"] = verdict(None if frames_lost is None else frames_lost == 0, frames_lost,
                                 LIMITS["frames_lost"])
    inv["completed"] = verdict(completed, len(tr.fault), LIMITS["completed"])
    for name, key in (("sigma_a_vs_passive", "sigma_a_vs_passive_max_pct"),
                      ("sigma_fd_vs_passive", "sigma_fd_vs_passive_max_pct")):
        r = ratios.get(name)
        if key not in bounds:
            inv[name] = verdict(None, r, "no bound set")
        elif fault in NO_RECOVERY:
            # the plant stops with the link: its truth covers part of the road, no comparison
            inv[name] = verdict(None, r, f"<= {bounds[key]:g} % (not compared: the run ends with the link)")
        else:
            inv[name] = verdict(r is not None and math.isfinite(r) and r <= bounds[key], r,
                                f"<= {bounds[key]:g} %")
    ux_ticks, ux_word = unexplained_faults(tr, fault, start, window)
    inv["unexplained_faults"] = verdict(ux_ticks == 0 if tr.fault else None, ux_ticks, LIMITS["unexplained_faults"])
    figs.update(both_on_ticks=both, min_dead_gap_ticks=gap, charge_at_cut_ticks=at_cut,
                unexplained_fault_ticks=ux_ticks, unexplained_fault_word=ux_word)
    return inv, figs


def crashed(error: str) -> dict:
    """The invariants of a scenario that never produced a trace: only `completed`, failed."""
    inv = {name: verdict(None, None, LIMITS[name]) for name in NAMES}
    inv["completed"] = verdict(False, error, LIMITS["completed"])
    return inv
