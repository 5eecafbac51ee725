"""`eha gains`: design the firmware's LQG gain table with python-control and regenerate the
generated constants module firmware_py/constants.py.

Sources (each hashed into the module, so a stale module is detectable):
  * the parameter set (plant_sim params; default the one named in firmware_py/firmware.toml),
  * the calibration file plant_sim/data/calibration.toml (ADC scales, valid bands, noise),
  * the firmware design file firmware_py/firmware.toml (speed grid, thresholds, fault timing).
The gain table per speed bin comes from tools.firmware.design.lqg_gain_table (dlqr on the exactly
discretised eq (25) cost, dlqe-based steady-state Kalman filter on the road-augmented model).
Nothing in the generated module is typed in by hand.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np

import firmware_py
from eha_common.errors import InputError
from eha_common.tomlfields import check_known, read_toml, typed_field
from firmware_py import hal
from plant_sim.params import ParamSet, load_params
from plant_sim.sensors import Calibration, load_calibration
from tools.firmware.constcheck import Preimage, compare_constants, read_module_constants
from tools.firmware.design import N_SUBSETS, LqrWeights, lqg_gain_table, regulator_gain

FIRMWARE_DIR = Path(firmware_py.__file__).parent
DESIGN_FILE = FIRMWARE_DIR / "firmware.toml"
CONSTANTS_FILE = FIRMWARE_DIR / "constants.py"
DESIGN_SCHEMA = "eha-firmware-design"


class DesignFileError(InputError):
    """firmware.toml is invalid; the message names the file and the field."""


@dataclass(frozen=True)
class FirmwareDesign:
    params: str
    control_period_s: float
    speed0_m_s: float
    speed_step_m_s: float
    bins: int
    road_class: str
    force_sigma_n: float
    lqr_with_inertia: bool
    tyre_weight_on: str
    mode: str
    modes: Mapping[str, Mapping[str, float]]
    v_guard_m_s: float
    mode_fade_ticks: int
    charge_at_v: float
    discharge_at_v: float
    ov_cut_v: float
    ov_recover_v: float
    dead_ticks: int
    debounce_ticks: int
    stale_ticks: int
    recover_ticks: int
    est_limits: tuple[float, ...]
    est_max_residual_m: float
    est_residual_ticks: int
    source: str
    hash: str

    @property
    def speeds_m_s(self) -> list[float]:
        return [self.speed0_m_s + i * self.speed_step_m_s for i in range(self.bins)]

    def weights(self, mode: str | None = None) -> LqrWeights:
        """The regulator's eq (23) weights of `mode` (default: the shipped [gain_table].mode)."""
        w = self.modes[self.mode if mode is None else mode]
        return LqrWeights(q_acc=w["q_acc"], q_deflection=w["q_deflection"], q_tyre=w["q_tyre"],
                          r_force=w["r_force"], tyre_weight_on=self.tyre_weight_on)


def _hash(data: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


_DESIGN_LAYOUT: dict[str, dict[str, type]] = {
    "gain_table": {"speed0_m_s": float, "speed_step_m_s": float, "bins": int, "road_class": str,
                   "force_sigma_n": float, "lqr_with_inertia": bool, "tyre_weight_on": str, "mode": str},
    "law": {"v_guard_m_s": float, "mode_fade_ticks": int},
    "energy": {"charge_at_v": float, "discharge_at_v": float, "ov_cut_v": float, "ov_recover_v": float,
               "dead_ticks": int, "debounce_ticks": int},
    "faults": {"stale_ticks": int, "recover_ticks": int, "est_limits": list, "est_max_residual_m": float,
               "est_residual_ticks": int},
}
# [modes.NAME]: the regulator's design inputs of each drive mode (docs/tuning.md). The run-time
# drive modes, in the order of their numbers (firmware_py.controller.MODE_*, the DBC's DriveMode):
# GT_MODE_K holds one regulator table per name; the balanced slot, the mode the firmware starts
# in, holds [gain_table].mode's design (balanced itself, or the paper's table of old)
MODE_NAMES = ("comfort", "balanced", "harvest")
START_MODE = "balanced"
OPTIONAL_MODES = ("paper",)      # the paper's weights, the table shipped until balanced can be
_MODE_LAYOUT = {"q_acc": float, "q_deflection": float, "q_tyre": float, "r_force": float}


def _get(src: str, where: str, table: Mapping[str, Any], key: str, kind: type) -> Any:
    return typed_field(src, where, table, key, kind, DesignFileError)


def load_design(path: str | Path | None = None) -> FirmwareDesign:
    p = Path(path) if path is not None else DESIGN_FILE
    data = read_toml(p, DesignFileError, "firmware design file")
    src = str(p)
    if data.get("schema") != DESIGN_SCHEMA or data.get("version") != 1:
        raise DesignFileError(f"{src}: schema/version = {data.get('schema')!r}/{data.get('version')!r}: "
                              f"expected {DESIGN_SCHEMA!r}/1")
    extra = sorted(set(data) - {"schema", "version", "params", "control_period_s", "modes", *_DESIGN_LAYOUT})
    if extra:
        raise DesignFileError(f"{src}: unknown key(s) {', '.join(extra)}")
    vals: dict[str, Any] = {"params": _get(src, "top level", data, "params", str),
                            "control_period_s": _get(src, "top level", data, "control_period_s", float)}
    for section, layout in _DESIGN_LAYOUT.items():
        t = data.get(section)
        if not isinstance(t, Mapping):
            raise DesignFileError(f"{src}: [{section}] table is missing")
        check_known(src, f"[{section}]", t, layout, DesignFileError)
        for key, kind in layout.items():
            vals[key] = _get(src, f"[{section}]", t, key, kind)
    modes = data.get("modes")
    if not isinstance(modes, Mapping):
        raise DesignFileError(f"{src}: [modes] table is missing (one [modes.NAME] per drive mode: "
                              f"{', '.join(MODE_NAMES)})")
    check_known(src, "[modes]", modes, MODE_NAMES + OPTIONAL_MODES, DesignFileError)
    vals["modes"] = {}
    for name in MODE_NAMES + tuple(n for n in OPTIONAL_MODES if n in modes):
        t = modes.get(name)
        if not isinstance(t, Mapping):
            raise DesignFileError(f"{src}: [modes.{name}] table is missing")
        check_known(src, f"[modes.{name}]", t, _MODE_LAYOUT, DesignFileError)
        vals["modes"][name] = {k: _get(src, f"[modes.{name}]", t, k, kind) for k, kind in _MODE_LAYOUT.items()}
        for k, v in vals["modes"][name].items():
            if not (math.isfinite(v) and (v > 0 if k == "r_force" else v >= 0)):
                raise DesignFileError(f"{src}: [modes.{name}].{k} = {v!r}: expected a finite number "
                                      f"{'> 0' if k == 'r_force' else '>= 0'}")
    d = FirmwareDesign(source=src, hash=_hash(data), **vals)
    checks = [
        (0 < d.control_period_s <= 0.1, "control_period_s", "0 < period <= 0.1 s"),
        (d.speed0_m_s > 0, "[gain_table].speed0_m_s", "> 0 m/s (the road state needs a speed)"),
        (d.speed_step_m_s > 0, "[gain_table].speed_step_m_s", "> 0 m/s"),
        (1 <= d.bins <= 64, "[gain_table].bins", "1 .. 64"),
        (d.force_sigma_n >= 0, "[gain_table].force_sigma_n", ">= 0 N"),
        (d.mode in d.modes, "[gain_table].mode", f"one of {', '.join(d.modes)} (a [modes.NAME] table)"),
        (d.tyre_weight_on in ("deflection", "load"), "[gain_table].tyre_weight_on", "'deflection' or 'load'"),
        (d.v_guard_m_s > 0, "[law].v_guard_m_s", "> 0 m/s"),
        (1 <= d.mode_fade_ticks <= 10000, "[law].mode_fade_ticks", "1 .. 10000 ticks"),
        (0 < d.charge_at_v < d.discharge_at_v < d.ov_recover_v < d.ov_cut_v, "[energy] thresholds",
         "0 < charge_at_v < discharge_at_v < ov_recover_v < ov_cut_v"),
        (d.dead_ticks >= 1, "[energy].dead_ticks", ">= 1 tick"),
        (d.debounce_ticks >= 1, "[energy].debounce_ticks", ">= 1 tick"),
        (d.stale_ticks >= 0, "[faults].stale_ticks", ">= 0"),
        (d.recover_ticks >= 1, "[faults].recover_ticks", ">= 1"),
        (len(d.est_limits) == 5, "[faults].est_limits", "5 values (one per estimator state)"),
        (d.est_residual_ticks >= 1, "[faults].est_residual_ticks", ">= 1"),
    ]
    for ok, field, expected in checks:
        if not ok:
            raise DesignFileError(f"{src}: {field}: expected {expected}")
    return d


def check_channel_order(cal: Calibration) -> None:
    if cal.names != hal.ADC_CHANNEL_NAMES:
        raise InputError(f"{cal.source}: channels {list(cal.names)}: expected exactly "
                         f"{list(hal.ADC_CHANNEL_NAMES)} in firmware_py/hal.py's ADC order")
    if cal.adc_bits != hal.ADC_BITS or cal.vref_v != hal.ADC_VREF_V:
        raise InputError(f"{cal.source}: [adc] bits={cal.adc_bits}, vref_v={cal.vref_v}: expected "
                         f"{hal.ADC_BITS} and {hal.ADC_VREF_V} (the DSP's converter)")


def rounding_preimages(params: ParamSet, cal: Calibration) -> dict[str, Preimage]:
    """The floats that the integer constants are rounded from (the staleness check needs them
    to tell a rounding edge from a real change)."""
    gen, sp = params.generator, cal.speed
    ohm_per_code = gen.digipot_max_ohm / (gen.digipot_taps - 1)
    return {
        "DIGIPOT_PASSIVE_CODE": Preimage((gen.passive_resistance_ohm - gen.digipot_wiper_ohm) / ohm_per_code, "round"),
        "SPEED_VALID_MAX_COUNT": Preimage(sp.valid_max_m_s * sp.units_per_m_s, "floor"),
        "SPEED_MAX_STEP_COUNT": Preimage(sp.max_step_m_s * sp.units_per_m_s, "floor"),
    }


def build_constants(params: ParamSet, cal: Calibration, design: FirmwareDesign) -> dict[str, Any]:
    """Every constant of firmware_py/constants.py, in file order."""
    check_channel_order(cal)
    pre = rounding_preimages(params, cal)
    gen, eha = params.generator, params.eha
    if gen.digipot_taps != hal.DIGIPOT_CODE_MAX + 1:
        raise InputError(f"{params.source}: [generator].digipot_taps = {gen.digipot_taps}: the firmware "
                         f"drives an 8-bit digipot ({hal.DIGIPOT_CODE_MAX + 1} taps)")
    meas = ("sprung_acc", "unsprung_acc", "deflection")
    meas_var = np.array([cal.channel(n).noise_sigma ** 2 + cal.channel(n).quantisation_var for n in meas])
    weights = design.weights()
    table = lqg_gain_table(params, design.speeds_m_s, design.control_period_s, meas_var, design.force_sigma_n,
                           weights, design.road_class, design.lqr_with_inertia)
    # one regulator table per run-time drive mode (the Kalman filter is the same for all)
    mode_k: list[float] = []
    for name in MODE_NAMES:
        if name == START_MODE:
            mode_k.extend(float(v) for b in table for v in b.k)
            continue
        for u in design.speeds_m_s:
            ku, _ = regulator_gain(params, float(u), design.control_period_s, design.weights(name),
                                   design.road_class, design.lqr_with_inertia)
            mode_k.extend(float(v) for v in ku)
    ratio = eha.shaft_ratio_rad_per_m
    kc = ratio ** 2 * eha.volumetric_efficiency / eha.mechanical_efficiency * gen.ke_si_v_s_per_rad * gen.kt_n_m_per_a
    ohm_per_code = gen.digipot_max_ohm / (gen.digipot_taps - 1)
    passive_code = min(max(int(round(pre["DIGIPOT_PASSIVE_CODE"].value)), 0), gen.digipot_taps - 1)
    sp = cal.speed
    c: dict[str, Any] = {
        "PARAM_SET_NAME": params.name,
        "PARAM_SET_SOURCE": design.params,
        "PARAM_HASH": params.hash,
        "CALIBRATION_HASH": cal.hash,
        "DESIGN_HASH": design.hash,
        "CONTROL_PERIOD_S": design.control_period_s,
        "ADC_ZERO_COUNT": tuple(ch.zero_count for ch in cal.channels),
        "ADC_UNIT_PER_COUNT": tuple(ch.unit_per_count for ch in cal.channels),
        "ADC_VALID_MIN": tuple(ch.valid_min_count for ch in cal.channels),
        "ADC_VALID_MAX": tuple(ch.valid_max_count for ch in cal.channels),
        "ADC_STUCK_TICKS": tuple(ch.stuck_ticks for ch in cal.channels),
        # a count at or below / at or above these (inside the valid band) is the sensor at its
        # full scale: clipped; -1 where the sensor's range starts at the band's end (the
        # supercap divider's 0 V is an empty bank)
        "ADC_CLIP_MIN": tuple(ch.clip_min_count if ch.clip_min_count > ch.valid_min_count else -1
                              for ch in cal.channels),
        "ADC_CLIP_MAX": tuple(ch.clip_max_count for ch in cal.channels),
        "SPEED_M_S_PER_COUNT": 1.0 / sp.units_per_m_s,
        "SPEED_VALID_MAX_COUNT": int(math.floor(pre["SPEED_VALID_MAX_COUNT"].value)),
        "SPEED_MAX_STEP_COUNT": int(math.floor(pre["SPEED_MAX_STEP_COUNT"].value)),
        "EHA_KC": kc,
        "EHA_R_SERIES_OHM": gen.winding_resistance_ohm + gen.regen_circuit_resistance_ohm,
        "EHA_C2_N_S2_PER_M2": eha.pipeline_coefficient_n_s2_per_m2,
        "EHA_N_PER_A": ratio * gen.kt_n_m_per_a / eha.mechanical_efficiency,
        "EHA_CE_RMIN_N_S_PER_M": kc / (gen.winding_resistance_ohm + gen.regen_circuit_resistance_ohm
                                        + gen.digipot_resistance_ohm(0)),
        "EHA_CE_RMAX_N_S_PER_M": kc / (gen.winding_resistance_ohm + gen.regen_circuit_resistance_ohm
                                        + gen.digipot_resistance_ohm(gen.digipot_taps - 1)),
        "DIGIPOT_WIPER_OHM": gen.digipot_wiper_ohm,
        "DIGIPOT_OHM_PER_CODE": ohm_per_code,
        "DIGIPOT_CODE_PER_OHM": 1.0 / ohm_per_code,
        "DIGIPOT_CODE_RMAX": gen.digipot_taps - 1,
        "DIGIPOT_PASSIVE_CODE": passive_code,
        "R_MIN_OHM": gen.digipot_resistance_ohm(0),
        "R_MAX_OHM": gen.digipot_resistance_ohm(gen.digipot_taps - 1),
        "V_GUARD_M_S": design.v_guard_m_s,
        "MODE_COUNT": len(MODE_NAMES),
        "MODE_START": MODE_NAMES.index(START_MODE),
        "MODE_FADE_TICKS": design.mode_fade_ticks,
        "EM_CHARGE_AT_V": design.charge_at_v,
        "EM_DISCHARGE_AT_V": design.discharge_at_v,
        "EM_OV_CUT_V": design.ov_cut_v,
        "EM_OV_RECOVER_V": design.ov_recover_v,
        "EM_OV_HARD_V": params.storage.supercap_max_v,
        "EM_CHARGE_DROP_V2_PER_A2": params.storage.supercap_esr_ohm * params.storage.boost1_efficiency
        * gen.regen_circuit_resistance_ohm,
        "EM_DISCHARGE_RISE_V2": params.storage.supercap_esr_ohm * params.storage.boost2_max_power_w,
        "EM_DEAD_TICKS": design.dead_ticks,
        "EM_DEBOUNCE_TICKS": design.debounce_ticks,
        "FAULT_STALE_TICKS": design.stale_ticks,
        "FAULT_RECOVER_TICKS": design.recover_ticks,
        "EST_LIMITS": design.est_limits,
        "EST_MAX_RESIDUAL_M": design.est_max_residual_m,
        "EST_RESIDUAL_TICKS": design.est_residual_ticks,
        "STOP_BUMP_M": -params.end_stops.bump_travel_m,
        "STOP_REBOUND_M": params.end_stops.rebound_travel_m,
        "STOP_K1_N_PER_M": params.end_stops.linear_n_per_m,
        "STOP_K3_N_PER_M3": params.end_stops.cubic_n_per_m3,
        "GT_BINS": design.bins,
        "GT_SUBSETS": N_SUBSETS,
        "GT_SPEED0_M_S": design.speed0_m_s,
        "GT_SPEED_STEP_M_S": design.speed_step_m_s,
        "GT_INV_SPEED_STEP_S_PER_M": 1.0 / design.speed_step_m_s,
        "GT_SPEEDS_M_S": tuple(design.speeds_m_s),
        "GT_M": tuple(float(v) for b in table for v in b.m.reshape(-1)),
        "GT_NF": tuple(float(v) for b in table for v in b.nf.reshape(-1)),
        "GT_L": tuple(float(v) for b in table for v in b.lf.reshape(-1)),
        "GT_AD": tuple(float(v) for b in table for v in b.ad.reshape(-1)),
        "GT_BD": tuple(float(v) for b in table for v in b.bd),
        "GT_K": tuple(float(v) for b in table for v in b.k),
        "GT_MODE_K": tuple(mode_k),
        "GT_LQR_POLE_MAX_ABS": max(float(np.max(np.abs(b.lqr_poles))) for b in table),
        "GT_KALMAN_POLE_MAX_ABS": max(float(np.max(np.abs(b.kalman_poles))) for b in table),
    }
    return c


_DOCS = {
    "ADC_ZERO_COUNT": "per channel (hal.ADC_* order): count that reads 0",
    "ADC_UNIT_PER_COUNT": "value = (count - zero) * unit_per_count",
    "EHA_KC": "c_e(R) = EHA_KC / (EHA_R_SERIES_OHM + R)  [N s/m]",
    "EHA_N_PER_A": "electrical EHA force per generator ampere (2 pi A / q) kt / eta_m",
    "EHA_CE_RMIN_N_S_PER_M": "c_e at the digipot's code 0 (most force) and at its last code (least force)",
    "ADC_CLIP_MIN": "per channel: at or below (and in the band) the sensor reads its full scale; -1: never",
    "EM_OV_HARD_V": "no charging while the supercap's terminal reads at or above (the bank's rating)",
    "EM_CHARGE_DROP_V2_PER_A2": "bank = terminal - K I^2 / terminal while charging (ESR eta1 R0)",
    "EM_DISCHARGE_RISE_V2": "bank <= terminal + K / terminal while gate B feeds boost 2 (ESR P2_max)",
    "STOP_BUMP_M": "end stops: contact below STOP_BUMP_M and above STOP_REBOUND_M, F = s (k1 + k3 s^2)",
    "GT_M": "per bin and subset (mask of dropped measurements), 5x5 row-major: (I - Lf C) Ad",
    "GT_NF": "per bin and subset, 5: (I - Lf C) Bd - Lf D",
    "GT_L": "per bin and subset, 5x3 row-major: filter gain Lf on [x2'', x1'', x2-x1]",
    "GT_AD": "per bin, 5x5 row-major: Ad (predict-only when no fresh measurement)",
    "GT_BD": "per bin, 5: Bd",
    "GT_K": "per bin, 5: F = -K x  (dlqr, Van Loan cost of eq (25)); the start mode's table",
    "GT_MODE_K": "per drive mode (MODE_* order: comfort, balanced, harvest), per bin, 5: that mode's K",
    "MODE_FADE_TICKS": "a drive-mode switch cross-fades the desired force over this many ticks",
}


def _lit(v: Any) -> str:
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, tuple):
        items = [_lit(e) for e in v]
        if len(items) <= 6:
            return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"
        lines = []
        for i in range(0, len(items), 5):
            lines.append("    " + ", ".join(items[i:i + 5]) + ",")
        return "(\n" + "\n".join(lines) + "\n)"
    raise TypeError(f"cannot render {type(v).__name__}")


def render_constants(c: Mapping[str, Any], params: ParamSet, cal: Calibration, design: FirmwareDesign) -> str:
    out = [
        '"""GENERATED by `eha gains` (tools/gains.py). Do not edit: change the sources and regenerate.',
        "",
        f"Parameter set: {params.name} (hash {params.hash}).",
        f"Calibration:   plant_sim/data/calibration.toml (hash {cal.hash}).",
        f"Design:        firmware_py/firmware.toml (hash {design.hash}).",
        '"""',
        "",
        "# fmt: off",
    ]
    for k, v in c.items():
        if k in _DOCS:
            out.append(f"# {_DOCS[k]}")
        out.append(f"{k} = {_lit(v)}")
    return "\n".join(out) + "\n"


class Generated(NamedTuple):
    text: str                         # the module as `eha gains` writes it
    constants: dict[str, Any]         # its values, in file order
    preimages: dict[str, Preimage]    # the floats its integer constants are rounded from


def generate(params_name: str | None = None, calibration_path: str | None = None,
             design_path: str | None = None) -> Generated:
    design = load_design(design_path)
    params = load_params(params_name or design.params)
    if params_name is not None:
        design = FirmwareDesign(**{**design.__dict__, "params": params_name})
    cal = load_calibration(calibration_path)
    c = build_constants(params, cal, design)
    return Generated(render_constants(c, params, cal, design), c, rounding_preimages(params, cal))


def stale_constants(path: str | Path, fresh: Generated) -> list[str]:
    """What differs between the module at `path` and a fresh generation, by the rule of
    tools.firmware.constcheck (hashes exact, floats within float32 rounding); empty when current."""
    p = Path(path)
    if not p.exists():
        return [f"{p}: missing"]
    return compare_constants(read_module_constants(p), fresh.constants, fresh.preimages)


