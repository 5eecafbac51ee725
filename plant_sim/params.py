"""Parameter sets: one frozen dataclass per physical subsystem, and the one place that loads,
validates and writes them.

A parameter file is TOML:

    schema = "eha-params"
    version = 1
    name = "paper_table1"
    description = "..."
    [quarter_car]   ...   (QuarterCarParams)
    [eha]           ...   (EhaParams)
    [generator]     ...   (GeneratorParams)
    [storage]       ...   (StorageParams)
    [effects]       ...   (EffectsParams; optional table, every field defaults to 0 = off)

Every field of the first four tables is required; an unknown key, a missing field, a wrong
type or a value outside its physical range is a ParameterError naming the file and the field.
Units are in the field names. `load_params("paper_table1")` finds the files shipped in
plant_sim/data; any other argument is a path.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

from eha_common.errors import ParameterError
from eha_common.tomlfields import read_toml

SCHEMA = "eha-params"
SCHEMA_VERSION = 1
DATA_DIR = Path(__file__).parent / "data"
GRAVITY_M_S2 = 9.81


def _num(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
         hi_open: bool = False, unit: str = "", integer: bool = False, default: Any = dataclasses.MISSING):
    """A numeric field with its physical range (used by validation and in error messages)."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "unit": unit, "integer": integer}
    return field(default=default, metadata=meta)


def _choice(*choices: str, default: Any = dataclasses.MISSING):
    return field(default=default, metadata={"choices": choices})


@dataclass(frozen=True)
class QuarterCarParams:
    """Quarter car, paper eq (1)-(2)."""
    sprung_mass_kg: float = _num(0, lo_open=True, unit="kg")
    unsprung_mass_kg: float = _num(0, lo_open=True, unit="kg")
    spring_stiffness_n_per_m: float = _num(0, lo_open=True, unit="N/m")
    inherent_damping_n_s_per_m: float = _num(0, unit="N s/m")
    tyre_stiffness_n_per_m: float = _num(0, lo_open=True, unit="N/m")

    @property
    def static_load_n(self) -> float:
        """G = (ms + mu) g, the static wheel load of the sigma_Fd <= G/3 constraint."""
        return (self.sprung_mass_kg + self.unsprung_mass_kg) * GRAVITY_M_S2


@dataclass(frozen=True)
class EhaParams:
    """Hydraulic cylinder, pipeline and hydraulic motor (paper eq (5)-(11)).

    form: "paper_literal" keeps eq (15)-(22) as printed (v^2 pipeline term, eq (19) current,
    no rotor inertia); "consistent" uses v|v|, the corrected current and the reflected rotor
    inertia (docs/physics.md#corrections-of-the-paper)."""
    form: str = _choice("paper_literal", "consistent")
    piston_area_m2: float = _num(0, 1e-2, lo_open=True, unit="m^2")
    motor_displacement_ml_per_rev: float = _num(0, 100, lo_open=True, unit="mL/r")
    volumetric_efficiency: float = _num(0, 1, lo_open=True)
    mechanical_efficiency: float = _num(0, 1, lo_open=True)
    rotor_inertia_kg_m2: float = _num(0, 1, unit="kg m^2")
    oil_density_kg_m3: float = _num(0, lo_open=True, unit="kg/m^3")
    pipe_diameter_m: float = _num(0, 1, lo_open=True, unit="m")
    pipe_length_m: float = _num(0, 100, unit="m")
    pipe_friction_coefficient: float = _num(0)
    local_loss_coefficient: float = _num(0)

    @property
    def displacement_m3_per_rev(self) -> float:
        return self.motor_displacement_ml_per_rev * 1e-6

    @property
    def shaft_ratio_rad_per_m(self) -> float:
        """Motor angular velocity per rod velocity: omega = (2 pi A / q) eta_v v (eq 9-10)."""
        return 2.0 * math.pi * self.piston_area_m2 / self.displacement_m3_per_rev

    @property
    def pipeline_coefficient_n_s2_per_m2(self) -> float:
        """C2 of eq (16)-(17): F_pipe = C2 v|v| (consistent form)."""
        d = self.pipe_diameter_m
        k = self.pipe_friction_coefficient * self.pipe_length_m / d + self.local_loss_coefficient
        return k * 8.0 * self.oil_density_kg_m3 * self.piston_area_m2 ** 3 / (math.pi ** 2 * d ** 4)

    @property
    def reflected_mass_kg(self) -> float:
        """Rotor inertia seen at the rod: m_J = J (2 pi A / q)^2 eta_v / eta_m (docs/physics.md#item-5)."""
        return (self.rotor_inertia_kg_m2 * self.shaft_ratio_rad_per_m ** 2
                * self.volumetric_efficiency / self.mechanical_efficiency)


@dataclass(frozen=True)
class GeneratorParams:
    """Brushless generator and its load loop: E = ke n (eq 14), U = E - I(r+R) = I R0 (eq 12).
    R is the digital potentiometer (the controller's actuator)."""
    ke_v_min_per_rev: float = _num(0, 1, lo_open=True, unit="V min/r")
    winding_resistance_ohm: float = _num(0, unit="ohm")
    regen_circuit_resistance_ohm: float = _num(0, lo_open=True, unit="ohm")
    digipot_max_ohm: float = _num(0, 1e6, lo_open=True, unit="ohm")
    digipot_taps: int = _num(2, 65536, unit="taps", integer=True)
    digipot_wiper_ohm: float = _num(0, unit="ohm")
    passive_resistance_ohm: float = _num(0, unit="ohm")

    @property
    def ke_si_v_s_per_rad(self) -> float:
        """ke in SI: E = ke_si omega; ke_si = ke * 60 / (2 pi)."""
        return self.ke_v_min_per_rev * 60.0 / (2.0 * math.pi)

    @property
    def kt_n_m_per_a(self) -> float:
        """Ideal BLDC: kt = ke_si (docs/physics.md#item-2)."""
        return self.ke_si_v_s_per_rad

    def digipot_resistance_ohm(self, code: int) -> float:
        """Resistance of digipot code 0..taps-1: the wiper plus a linear fraction of the track."""
        return self.digipot_wiper_ohm + self.digipot_max_ohm * code / (self.digipot_taps - 1)


@dataclass(frozen=True)
class StorageParams:
    """Rectifier, boost 1, supercap bank, MOSFET A/B, boost 2, series diode, 12 V battery.

    discharge_topology: "literal" is the paper's Figure 2: with MOSFET A off (bank
    discharging) the generator has no load path (open circuit: no current, no regeneration,
    no controllable damping, docs/physics.md#item-10). "bypass" is the documented alternative:
    while A is off and B on, boost 1's output feeds boost 2 directly, so the generator keeps
    its load. Both gates off is open circuit in either topology (the firmware's safe state)."""
    supercap_capacitance_f: float = _num(0, lo_open=True, unit="F")
    supercap_esr_ohm: float = _num(0, unit="ohm")
    supercap_max_v: float = _num(0, lo_open=True, unit="V")
    supercap_initial_v: float = _num(0, unit="V")
    boost1_efficiency: float = _num(0, 1, lo_open=True)
    boost1_output_v: float = _num(0, lo_open=True, unit="V")
    boost2_efficiency: float = _num(0, 1, lo_open=True)
    boost2_max_power_w: float = _num(0, unit="W")
    boost2_output_v: float = _num(0, lo_open=True, unit="V")
    battery_capacity_ah: float = _num(0, lo_open=True, unit="Ah")
    battery_nominal_v: float = _num(0, lo_open=True, unit="V")
    battery_internal_resistance_ohm: float = _num(0, unit="ohm")
    battery_initial_soc: float = _num(0, 1)
    series_diode_drop_v: float = _num(0, 5, unit="V")
    discharge_topology: str = _choice("literal", "bypass")
    # Lead-acid rest (open-circuit) voltage, linear in state of charge between these two.
    # Defaults: the usual 12 V lead-acid table, ~11.9 V flat to ~12.7 V full.
    battery_ocv_empty_v: float = _num(0, lo_open=True, unit="V", default=11.9)
    battery_ocv_full_v: float = _num(0, lo_open=True, unit="V", default=12.7)


@dataclass(frozen=True)
class EffectsParams:
    """Extra physical effects beyond the paper's model; every size 0 means the effect is off.
    The same terms are used by the plant and by the discrepancy workflow (plant_sim.effects)."""
    coulomb_friction_n: float = _num(0, unit="N", default=0.0)
    oil_compressibility_n_per_m: float = _num(0, unit="N/m (series stiffness; 0 = rigid)", default=0.0)
    force_offset_n: float = _num(unit="N", default=0.0)
    backlash_m: float = _num(0, 0.05, unit="m", default=0.0)
    rectifier_drop_v: float = _num(0, 10, unit="V", default=0.0)
    sensor_delay_s: float = _num(0, 0.1, unit="s", default=0.0)


@dataclass(frozen=True)
class EndStopParams:
    """Bump and rebound stops (docs/physics.md#end-stops): progressive elastomer buffers between
    the sprung and the unsprung mass. A stop acts only past its travel from the static ride
    height (compression: x2 - x1 < -bump_travel_m; extension: x2 - x1 > rebound_travel_m),
    with the force F(s) = linear_n_per_m s + cubic_n_per_m3 s^3 on the penetration s >= 0
    (a polyurethane jounce bumper's characteristic: soft at first contact, stiffening as it
    compresses towards its solid height). Defaults: 75 mm free travel each way; 1.1 kN at
    10 mm, 10 kN at 20 mm, 68 kN at 40 mm, so even a class E road at 40 m/s with the generator
    open stays inside 140 mm (tests/plant_sim/test_end_stops.py)."""
    bump_travel_m: float = _num(0, 1, lo_open=True, unit="m", default=0.075)
    rebound_travel_m: float = _num(0, 1, lo_open=True, unit="m", default=0.075)
    linear_n_per_m: float = _num(0, unit="N/m", default=1.0e5)
    cubic_n_per_m3: float = _num(0, unit="N/m^3", default=1.0e9)

    def force_n(self, penetration_m: float) -> float:
        """F(s) of the stop at penetration s >= 0 (0 for s <= 0)."""
        s = max(float(penetration_m), 0.0)
        return s * (self.linear_n_per_m + self.cubic_n_per_m3 * s * s)


SECTIONS: dict[str, type] = {
    "quarter_car": QuarterCarParams,
    "eha": EhaParams,
    "generator": GeneratorParams,
    "storage": StorageParams,
    "effects": EffectsParams,
    "end_stops": EndStopParams,
}
OPTIONAL_SECTIONS = {"effects", "end_stops"}


@dataclass(frozen=True)
class ParamSet:
    """A whole, validated parameter set."""
    name: str
    description: str
    quarter_car: QuarterCarParams
    eha: EhaParams
    generator: GeneratorParams
    storage: StorageParams
    effects: EffectsParams = EffectsParams()
    end_stops: EndStopParams = EndStopParams()
    source: str = "<memory>"

    def to_dict(self) -> dict[str, Any]:
        """Plain dict in the file layout (the hash and the writer use this)."""
        out: dict[str, Any] = {"schema": SCHEMA, "version": SCHEMA_VERSION,
                               "name": self.name, "description": self.description}
        for section in SECTIONS:
            out[section] = dataclasses.asdict(getattr(self, section))
        return out

    @property
    def hash(self) -> str:
        """sha256 (first 16 hex digits) of the physical values; name/description do not count."""
        body = {k: v for k, v in self.to_dict().items() if k in SECTIONS}
        return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()[:16]

    def with_values(self, **sections: Mapping[str, Any]) -> "ParamSet":
        """A copy with some fields replaced, validated like a file: with_values(eha={"piston_area_m2": 8e-4})."""
        d = self.to_dict()
        for section, values in sections.items():
            if section not in SECTIONS:
                raise ParameterError(f"{self.source}: unknown section [{section}]; expected one of {sorted(SECTIONS)}")
            d[section] = {**d[section], **dict(values)}
        return params_from_dict(d, source=self.source)


def _check_field(source: str, section: str, f: dataclasses.Field, value: Any) -> Any:
    where = f"{source}: [{section}].{f.name}"
    meta = f.metadata
    if "choices" in meta:
        if not isinstance(value, str) or value not in meta["choices"]:
            raise ParameterError(f"{where} = {value!r}: expected one of {', '.join(meta['choices'])}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{where} = {value!r}: expected a number")
    if meta.get("integer"):
        if isinstance(value, float) and not value.is_integer():
            raise ParameterError(f"{where} = {value!r}: expected an integer")
        value = int(value)
    else:
        value = float(value)
    if not math.isfinite(value):
        raise ParameterError(f"{where} = {value!r}: expected a finite number")
    lo, hi, unit = meta.get("lo"), meta.get("hi"), meta.get("unit", "")
    bad_lo = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
    bad_hi = hi is not None and (value >= hi if meta.get("hi_open") else value > hi)
    if bad_lo or bad_hi:
        lo_s = "" if lo is None else f"{'>' if meta.get('lo_open') else '>='} {lo:g}"
        hi_s = "" if hi is None else f"{'<' if meta.get('hi_open') else '<='} {hi:g}"
        rng = " and ".join(s for s in (lo_s, hi_s) if s)
        raise ParameterError(f"{where} = {value!r}: expected {rng}{(' ' + unit) if unit else ''}")
    return value


def _build_section(source: str, section: str, cls: type, table: Any) -> Any:
    if not isinstance(table, Mapping):
        raise ParameterError(f"{source}: [{section}] must be a table, got {type(table).__name__}")
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ParameterError(f"{source}: [{section}] unknown key(s) {', '.join(unknown)}; "
                             f"expected keys: {', '.join(known)}")
    values = {}
    for name, f in known.items():
        if name not in table:
            if f.default is dataclasses.MISSING:
                raise ParameterError(f"{source}: [{section}].{name} is missing")
            continue
        values[name] = _check_field(source, section, f, table[name])
    return cls(**values)


def params_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> ParamSet:
    """Validate a dict in the file layout and build a ParamSet."""
    if data.get("schema") != SCHEMA:
        raise ParameterError(f"{source}: schema = {data.get('schema')!r}: expected {SCHEMA!r}")
    if data.get("version") != SCHEMA_VERSION:
        raise ParameterError(f"{source}: version = {data.get('version')!r}: expected {SCHEMA_VERSION}")
    top_known = {"schema", "version", "name", "description", *SECTIONS}
    unknown = sorted(set(data) - top_known)
    if unknown:
        raise ParameterError(f"{source}: unknown top-level key(s) {', '.join(unknown)}; "
                             f"expected: {', '.join(sorted(top_known))}")
    for key in ("name", "description"):
        if not isinstance(data.get(key), str):
            raise ParameterError(f"{source}: {key} is missing or not a string")
    built = {}
    for section, cls in SECTIONS.items():
        if section not in data:
            if section in OPTIONAL_SECTIONS:
                built[section] = cls()
                continue
            raise ParameterError(f"{source}: section [{section}] is missing")
        built[section] = _build_section(source, section, cls, data[section])
    storage = built["storage"]
    if storage.supercap_initial_v > storage.supercap_max_v:
        raise ParameterError(f"{source}: [storage].supercap_initial_v = {storage.supercap_initial_v}: "
                             f"expected <= supercap_max_v = {storage.supercap_max_v} V")
    if storage.battery_ocv_full_v <= storage.battery_ocv_empty_v:
        raise ParameterError(f"{source}: [storage].battery_ocv_full_v = {storage.battery_ocv_full_v}: "
                             f"expected > battery_ocv_empty_v = {storage.battery_ocv_empty_v} V")
    gen = built["generator"]
    if gen.passive_resistance_ohm > gen.digipot_max_ohm + gen.digipot_wiper_ohm:
        raise ParameterError(f"{source}: [generator].passive_resistance_ohm = {gen.passive_resistance_ohm}: "
                             f"expected <= digipot_max_ohm + digipot_wiper_ohm = "
                             f"{gen.digipot_max_ohm + gen.digipot_wiper_ohm} ohm")
    return ParamSet(name=data["name"], description=data["description"], source=source, **built)


def shipped_sets() -> list[str]:
    """Names of the parameter sets in plant_sim/data (other TOML files there, such as the
    calibration, have another schema and are not parameter sets)."""
    names = []
    for path in sorted(DATA_DIR.glob("*.toml")):
        try:
            schema = tomllib.loads(path.read_text(encoding="utf-8")).get("schema")
        except (tomllib.TOMLDecodeError, UnicodeDecodeError):
            continue
        if schema == SCHEMA:
            names.append(path.stem)
    return names


def resolve_params_path(name_or_path: str | Path) -> Path:
    """A shipped set by name (plant_sim/data/NAME.toml) or a path to a TOML file."""
    p = Path(name_or_path)
    if p.suffix != ".toml" and not p.exists() and p.name in shipped_sets():
        return DATA_DIR / f"{p.name}.toml"
    if not p.exists():
        shipped = ", ".join(shipped_sets())
        raise ParameterError(f"{name_or_path}: no such parameter file; shipped sets: {shipped}")
    return p


def load_params(name_or_path: str | Path) -> ParamSet:
    """The one loader of parameter sets.

    Parameters
    ----------
    name_or_path : str or Path
        A shipped set's name (plant_sim/data/NAME.toml: paper_table1, before, calibrated,
        calibrated_before) or the path of a TOML file of the same schema.

    Returns
    -------
    ParamSet
        Frozen and validated, with its source path and content hash.

    Raises
    ------
    ParameterError
        No such set or file, a TOML syntax error, an unknown or missing field, a value of the
        wrong type or outside its range; the message names the file and the field.
    """
    path = resolve_params_path(name_or_path)
    return params_from_dict(read_toml(path, ParameterError, "parameter file"), source=str(path))


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def dumps_params(ps: ParamSet, provenance: Mapping[str, Any] | None = None) -> str:
    """TOML text of a parameter set; `provenance` lines become comments at the top."""
    lines = []
    for k, v in (provenance or {}).items():
        lines.append(f"# {k}: {v}")
    d = ps.to_dict()
    for key in ("schema", "version", "name", "description"):
        lines.append(f"{key} = {_toml_value(d[key])}")
    for section in SECTIONS:
        lines.append("")
        lines.append(f"[{section}]")
        for k, v in d[section].items():
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"
