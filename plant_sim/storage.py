"""The composite energy-recovery device of the paper's Figure 2, one control period at a time:
rectifier + boost 1 into the 25 F supercap bank (with ESR) through MOSFET A; boost 2 from the
bank through MOSFET B, the stabiliser and the series diode into the 12 V lead-acid battery.

The MOSFET gates are inputs (the firmware decides them). What each combination does:
* A on, B off: charge. The generator sees its regen load R0; boost 1 delivers eta1 P_reg into
  the bank while the bank is below boost 1's output voltage (above it boost 1 cannot push
  charge and its input power is lost in the converter).
* A off, B on: discharge. Boost 2 draws up to its maximum power from the bank. Literal
  topology: the generator has no load path (open circuit, I = 0). "bypass": boost 1's output
  goes straight to boost 2's input (taken before the bank), so the generator stays loaded;
  generator power boost 2 cannot take is lost.
* both off: open circuit, nothing moves (the firmware's safe state).
* both on: both converters work at once (the firmware's interlock should prevent it; the
  hardware itself would survive, so the plant models it rather than refusing).

One set of laws serves a scalar plant (Python floats) and a batch (arrays (P,)):
`storage_step`, the reference. Integration is explicit Euler per control period on the
bank's *energy* (never a negative energy); the time constants here are seconds, the period a
millisecond.

`ScalarStorage(sc, dt_s).step(vc, soc, p_reg, gate_a, gate_b)` is storage_step for Python
floats at a fixed period, written out for the scalar plant's per-period budget (no ops
indirection, no StorageStep object): the same expressions in the same order, so the same
bits (tests/plant_sim/test_plant_fast.py checks it against storage_step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

from plant_sim.params import StorageParams

SECONDS_PER_HOUR = 3600.0


@dataclass(frozen=True)
class StorageCoefficients:
    capacitance: float | np.ndarray
    esr: float | np.ndarray
    boost1_eff: float | np.ndarray
    boost1_v: float | np.ndarray
    boost2_eff: float | np.ndarray
    boost2_max_w: float | np.ndarray
    boost2_v: float | np.ndarray
    capacity_as: float | np.ndarray           # ampere-seconds
    r_batt: float | np.ndarray
    diode_v: float | np.ndarray
    ocv_empty: float | np.ndarray
    ocv_full: float | np.ndarray
    bypass: float | np.ndarray                # 1.0 "bypass", 0.0 "literal"

    @classmethod
    def from_params(cls, s: StorageParams) -> "StorageCoefficients":
        return cls(capacitance=s.supercap_capacitance_f, esr=s.supercap_esr_ohm,
                   boost1_eff=s.boost1_efficiency, boost1_v=s.boost1_output_v,
                   boost2_eff=s.boost2_efficiency, boost2_max_w=s.boost2_max_power_w,
                   boost2_v=s.boost2_output_v, capacity_as=s.battery_capacity_ah * SECONDS_PER_HOUR,
                   r_batt=s.battery_internal_resistance_ohm, diode_v=s.series_diode_drop_v,
                   ocv_empty=s.battery_ocv_empty_v, ocv_full=s.battery_ocv_full_v,
                   bypass=1.0 if s.discharge_topology == "bypass" else 0.0)

    @classmethod
    def stack(cls, storages: Sequence[StorageParams]) -> "StorageCoefficients":
        each = [cls.from_params(s) for s in storages]
        return cls(**{f.name: np.array([getattr(c, f.name) for c in each], dtype=float)
                      for f in fields(cls)})


def load_path(gate_a, gate_b, bypass):
    """1.0 when the generator has a load path, else 0.0 (see module docstring). Gates are
    0/1 (bool or float); arithmetic so floats and arrays both work."""
    return gate_a + (1.0 - gate_a) * gate_b * bypass


def battery_ocv(soc, sc: StorageCoefficients):
    return sc.ocv_empty + (sc.ocv_full - sc.ocv_empty) * soc


@dataclass(frozen=True)
class StorageStep:
    supercap_v: float | np.ndarray            # bank (capacitor) voltage after the period
    battery_soc: float | np.ndarray
    supercap_terminal_v: float | np.ndarray   # bank voltage + ESR drop during the period
    battery_terminal_v: float | np.ndarray
    supercap_current_a: float | np.ndarray    # + charging
    battery_current_a: float | np.ndarray     # + charging
    stored_power_w: float | np.ndarray        # into the bank's capacitance (after ESR loss)


class _FloatOps:
    """The few non-arithmetic operations of the storage laws, for Python floats: a scalar
    plant steps 1000 times a second and numpy's per-call cost would dominate."""
    minimum = staticmethod(min)
    maximum = staticmethod(max)
    sqrt = staticmethod(math.sqrt)

    @staticmethod
    def where(cond, a, b):
        return a if cond else b


class _ArrayOps:
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)
    sqrt = staticmethod(np.sqrt)
    where = staticmethod(np.where)


def _ops(*values):
    return _ArrayOps if any(isinstance(v, np.ndarray) for v in values) else _FloatOps


def _quadratic_current(power_w, v0, r, ops):
    """Current i >= 0 with (v0 + r i) i = power (a source of voltage v0 behind r taking
    power); the rationalised root is finite for r = 0 and for v0 = 0 with r > 0."""
    den = v0 + ops.sqrt(v0 * v0 + 4.0 * r * power_w)
    return 2.0 * power_w / ops.where(den > 0, den, math.inf)


def storage_step(supercap_v, battery_soc, regen_power_w, gate_a, gate_b, dt_s,
                 sc: StorageCoefficients, *, discharging: bool = True) -> StorageStep:
    """Advance the bank and the battery by dt_s with the regen circuit's mean input power
    regen_power_w (= I^2 R0, already 0 without a load path) and the gate levels held (0/1).
    Floats in (and float coefficients): floats out; any array: arrays.
    discharging=False is a caller's promise that gate B is off everywhere (skips boost 2)."""
    ops = _ops(supercap_v, battery_soc, regen_power_w, gate_a, gate_b, sc.capacitance)
    a, b, vc, soc = gate_a, gate_b, supercap_v, battery_soc
    p_b1 = sc.boost1_eff * regen_power_w
    p_to_bank = a * p_b1 * (vc < sc.boost1_v)
    e_bank = 0.5 * sc.capacitance * vc * vc
    ocv = battery_ocv(soc, sc)
    if not discharging:
        return _bank_step(vc, e_bank, soc, p_to_bank, 0.0, None, ocv, dt_s, sc, ops)
    p_gen_to_b2 = (1.0 - a) * b * sc.bypass * p_b1

    # Boost 2: what the bank can give this period (its energy, and at most the matched-load
    # power vc^2 / (4 ESR) through the ESR), plus the bypassed generator power.
    esr_ok = sc.esr > 0
    p_bank_max = ops.minimum(e_bank / dt_s,
                             ops.where(esr_ok, 0.999 * vc * vc / (4.0 * ops.where(esr_ok, sc.esr, 1.0)), math.inf))
    p_avail_in = p_gen_to_b2 + p_bank_max
    v_knee = ocv + sc.diode_v
    i_power = _quadratic_current(sc.boost2_eff * ops.minimum(sc.boost2_max_w, p_avail_in), v_knee, sc.r_batt, ops)
    headroom = sc.boost2_v - v_knee
    rb_ok = sc.r_batt > 0
    i_volt = ops.where(rb_ok, ops.maximum(headroom, 0.0) / ops.where(rb_ok, sc.r_batt, 1.0),
                       ops.where(headroom > 0, math.inf, 0.0))
    i_batt = b * (soc < 1.0) * ops.minimum(i_power, i_volt)
    p_b2_in = (v_knee + sc.r_batt * i_batt) * i_batt / sc.boost2_eff
    p_from_gen = ops.minimum(p_gen_to_b2, p_b2_in)
    p_from_bank = ops.minimum(p_b2_in - p_from_gen, p_bank_max)
    return _bank_step(vc, e_bank, soc, p_to_bank, p_from_bank, i_batt, ocv, dt_s, sc, ops)


def _bank_step(vc, e_bank, soc, p_to_bank, p_from_bank, i_batt, ocv, dt_s, sc, ops) -> StorageStep:
    p_net = p_to_bank - p_from_bank
    den = vc + ops.sqrt(ops.maximum(vc * vc + 4.0 * sc.esr * p_net, 0.0))
    i_cap = 2.0 * p_net / ops.where(den > 0, den, math.inf)    # 0 for an empty ideal bank
    p_stored = p_net - i_cap * i_cap * sc.esr
    vc_new = ops.sqrt(ops.maximum(e_bank + p_stored * dt_s, 0.0) * (2.0 / sc.capacitance))
    if i_batt is None:                                          # boost 2 idle everywhere
        soc_new, i_batt, v_batt = soc, 0.0 * soc, ocv
    else:
        soc_new = ops.minimum(soc + i_batt * dt_s / sc.capacity_as, 1.0)
        v_batt = ocv + i_batt * sc.r_batt
    return StorageStep(supercap_v=vc_new, battery_soc=soc_new, supercap_terminal_v=vc + i_cap * sc.esr,
                       battery_terminal_v=v_batt, supercap_current_a=i_cap,
                       battery_current_a=i_batt, stored_power_w=p_stored)


class ScalarStorage:
    """storage_step(vc, soc, p, a, b, dt_s, sc) for Python floats with dt_s and sc fixed,
    returning (supercap_v, battery_soc, supercap_terminal_v, battery_terminal_v,
    supercap_current_a, battery_current_a) (StorageStep's order, without stored_power_w).

    Every expression is storage_step's, evaluated in the same order; constants folded here
    (0.5 C, 4 ESR, ...) are exactly the sub-expressions storage_step evaluates first, and
    `b if b < a else a` is what the builtin min(a, b) returns (`b if b > a else a` for max,
    also for NaN and signed zeros), so the results are bit for bit those of storage_step."""

    __slots__ = ("dt_s", "_c")

    def __init__(self, sc: StorageCoefficients, dt_s: float) -> None:
        self.dt_s = dt_s
        esr_ok, rb_ok = sc.esr > 0, sc.r_batt > 0
        # one tuple, unpacked per step: cheaper than ~20 attribute loads
        self._c = (dt_s, sc.boost1_eff, sc.boost1_v, 0.5 * sc.capacitance, sc.ocv_empty, sc.ocv_full - sc.ocv_empty,
                   sc.bypass, sc.esr, esr_ok, 4.0 * (sc.esr if esr_ok else 1.0), 4.0 * sc.esr, sc.diode_v,
                   sc.boost2_eff, sc.boost2_max_w, sc.boost2_v, sc.r_batt, rb_ok, sc.r_batt if rb_ok else 1.0,
                   4.0 * sc.r_batt, 2.0 / sc.capacitance, sc.capacity_as)

    def step(self, vc: float, soc: float, regen_power_w: float, a: float, b: float) -> tuple:
        """One period; a, b the gate levels as 0.0/1.0 (storage_step's float form)."""
        (dt_s, boost1_eff, boost1_v, half_c, ocv_empty, ocv_span, bypass, esr, esr_ok, four_esr_guarded, four_esr,
         diode_v, boost2_eff, boost2_max_w, boost2_v, r_batt, rb_ok, rb_guarded, four_rb, two_over_c,
         capacity_as) = self._c
        sqrt = math.sqrt
        inf = math.inf
        p_b1 = boost1_eff * regen_power_w
        p_to_bank = a * p_b1 * (vc < boost1_v)
        e_bank = half_c * vc * vc
        ocv = ocv_empty + ocv_span * soc
        p_gen_to_b2 = (1.0 - a) * b * bypass * p_b1
        # boost 2 (storage_step's comments)
        x = e_bank / dt_s
        y = 0.999 * vc * vc / four_esr_guarded if esr_ok else inf
        p_bank_max = y if y < x else x
        p_avail_in = p_gen_to_b2 + p_bank_max
        v_knee = ocv + diode_v
        pw = boost2_eff * (p_avail_in if p_avail_in < boost2_max_w else boost2_max_w)
        den = v_knee + sqrt(v_knee * v_knee + four_rb * pw)
        i_power = 2.0 * pw / (den if den > 0 else inf)
        headroom = boost2_v - v_knee
        if rb_ok:
            i_volt = (0.0 if 0.0 > headroom else headroom) / rb_guarded
        else:
            i_volt = inf if headroom > 0 else 0.0
        i_batt = b * (soc < 1.0) * (i_volt if i_volt < i_power else i_power)
        p_b2_in = (v_knee + r_batt * i_batt) * i_batt / boost2_eff
        p_from_gen = p_b2_in if p_b2_in < p_gen_to_b2 else p_gen_to_b2
        x = p_b2_in - p_from_gen
        p_from_bank = p_bank_max if p_bank_max < x else x
        # the bank (_bank_step)
        p_net = p_to_bank - p_from_bank
        x = vc * vc + four_esr * p_net
        den = vc + sqrt(0.0 if 0.0 > x else x)
        i_cap = 2.0 * p_net / (den if den > 0 else inf)
        p_stored = p_net - i_cap * i_cap * esr
        x = e_bank + p_stored * dt_s
        vc_new = sqrt((0.0 if 0.0 > x else x) * two_over_c)
        x = soc + i_batt * dt_s / capacity_as
        soc_new = 1.0 if 1.0 < x else x
        return vc_new, soc_new, vc + i_cap * esr, ocv + i_batt * r_batt, i_cap, i_batt
