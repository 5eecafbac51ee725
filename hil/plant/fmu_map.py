"""The mapping file of an FMU as the plant (`--fmu-map MAP.toml`, docs/fmi.md): which coupling
and which FMU variable is which; the FMU itself is run by hil.plant.fmu.

The mapping file (TOML) names the coupling and connects the FMU's variables:

    schema = "eha-fmu-map"
    version = 1
    coupling = "whole_plant"          # or "vehicle_only" (road mode), "bench_damper" (bench mode)
    [inputs]                          # FMU variable = what the plant process feeds it
    zdot = "road_velocity_m_s"
    R = "load_resistance_ohm"
    [outputs]                         # FMU variable = the truth-file column it fills
    acc_body = "sprung_acc_m_s2"
    [parameters]                      # FMU variable = value set before its initialisation
    m_body = 400.0
    [settings]                        # FMU parameter = the plant process's setting it takes
    v0 = "supercap_initial_v"

Couplings (what must be connected; INPUT_SOURCES / the REQUIRED_* tuples):

* whole_plant: the FMU is the whole plant. Inputs: the road (road_velocity_m_s held over the
  step and/or road_displacement_m at the step's start) and the firmware's commands
  (load_resistance_ohm or digipot_code, gate_a, gate_b); outputs at least what our sensor
  model reads (sprung and unsprung acceleration, deflection, generator current, supercap
  voltage).
* vehicle_only: a vehicle model that knows nothing of our actuator. Our EHA, rectifier and
  storage stay native (plant_sim.actuator.NativeActuator); the FMU takes the damper force
  (damper_force_n, on the sprung mass, + up) and the road, and returns at least
  suspension_velocity_m_s and the two accelerations. The force applied over step k is the
  one of the velocity the FMU returned at the end of step k-1: one control period (1 ms) of
  coupling delay. Without suspension_deflection_m among the outputs the plant integrates the
  returned velocity for it (trapezoidal rule).
* bench_damper (the bench mode, hil.plant.bench_mode): the FMU is the damper on the
  vibration table. Inputs: table_displacement_m / table_velocity_m_s (the imposed motion at
  the sample's time) and load_resistance_ohm or digipot_code; outputs force_n and current_a
  (what the load cell and the current probe read) and optionally displacement_m.

Settings are the plant process's own values an FMU parameter can take: supercap_initial_v
(--supercap-initial-v, set only when given), control_period_s, and every field of the
--params parameter set as params.SECTION.FIELD (params.quarter_car.sprung_mass_kg, ...; an
FMU parameter named SECTION.FIELD takes it by name: our exported plant's parameters, so the
FMU runs the set the plant process was given).

Without a mapping file the names are taken as they are (mapping_by_names): every FMU input
named like a source is fed, every output named like a truth column fills it, every parameter
named like a setting takes it, and the coupling is vehicle_only if the FMU has a
damper_force_n input, else whole_plant (bench_damper in the bench mode): our own exported
plant (`eha export-fmu plant`) runs so. Truth-file columns nothing fills stay empty. A key,
source, column or setting the file gets wrong is FmuError (exit 2) naming the file and the key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from eha_common.errors import InputError
from eha_common.tomlfields import read_toml
from plant_sim.params import SECTIONS, ParamSet

SCHEMA = "eha-fmu-map"
SCHEMA_VERSION = 1
COUPLINGS = ("whole_plant", "vehicle_only", "bench_damper")

#: what the plant process can feed an FMU input, per coupling; (kind) is the FMI type family
INPUT_SOURCES: dict[str, dict[str, str]] = {
    "whole_plant": {"road_velocity_m_s": "real", "road_displacement_m": "real", "load_resistance_ohm": "real",
                    "digipot_code": "integer", "gate_a": "boolean", "gate_b": "boolean"},
    "vehicle_only": {"road_velocity_m_s": "real", "road_displacement_m": "real", "damper_force_n": "real"},
    "bench_damper": {"table_displacement_m": "real", "table_velocity_m_s": "real", "load_resistance_ohm": "real",
                     "digipot_code": "integer"},
}
#: the truth-file columns the FMU may fill (the plant process fills time_s, road_displacement_m,
#: the commands and, in vehicle_only, what our actuator computes)
ROAD_OUTPUTS = ("sprung_acc_m_s2", "unsprung_acc_m_s2", "suspension_deflection_m", "suspension_velocity_m_s",
                "sprung_velocity_m_s", "unsprung_velocity_m_s", "tyre_deflection_m", "tyre_dynamic_force_n",
                "actuator_force_n", "generator_current_a", "generator_emf_v", "regen_power_w", "supercap_voltage_v",
                "battery_voltage_v", "battery_soc", "supercap_bank_v")
VEHICLE_OUTPUTS = ROAD_OUTPUTS[:8]
OUTPUT_TARGETS = {"whole_plant": ROAD_OUTPUTS, "vehicle_only": VEHICLE_OUTPUTS,
                  "bench_damper": ("force_n", "current_a", "displacement_m")}
REQUIRED_OUTPUTS = {
    # what plant_sim/data/calibration.toml's channels read (their plant_output fields)
    "whole_plant": ("sprung_acc_m_s2", "unsprung_acc_m_s2", "suspension_deflection_m", "generator_current_a",
                    "supercap_voltage_v"),
    "vehicle_only": ("suspension_velocity_m_s", "sprung_acc_m_s2", "unsprung_acc_m_s2"),
    "bench_damper": ("force_n", "current_a"),
}
#: each entry: one of these sources must be connected
REQUIRED_INPUTS = {
    "whole_plant": (("road_velocity_m_s", "road_displacement_m"), ("load_resistance_ohm", "digipot_code"),
                    ("gate_a",), ("gate_b",)),
    "vehicle_only": (("road_velocity_m_s", "road_displacement_m"), ("damper_force_n",)),
    "bench_damper": (("table_displacement_m", "table_velocity_m_s"), ("load_resistance_ohm", "digipot_code")),
}
#: the plant process's settings an FMU parameter can take ([settings])
SETTINGS = ("supercap_initial_v", "control_period_s")
PARAM_SETTINGS = frozenset(f"params.{section}.{f}" for section, cls in SECTIONS.items()
                           for f in cls.__dataclass_fields__)
FMI_TYPES = {"string": ("String",), "real": ("Real", "Float64", "Float32"),
          "integer": ("Integer", "Int32", "Int64", "UInt8", "Int16"), "boolean": ("Boolean",)}


class FmuError(InputError):
    """A plant FMU or its mapping file cannot be used; the message names the file and the variable."""


@dataclass(frozen=True)
class FmuMapping:
    coupling: str
    inputs: Mapping[str, str]          # FMU variable -> source
    outputs: Mapping[str, str]         # FMU variable -> truth column
    parameters: Mapping[str, Any] = field(default_factory=dict)
    source: str = "<names as they are>"
    settings: Mapping[str, str] = field(default_factory=dict)   # FMU parameter -> SETTINGS name

    def filled(self) -> tuple[str, ...]:
        return tuple(self.outputs.values())


def load_mapping(path: str | Path, mode: str = "road") -> FmuMapping:
    """A mapping file, checked for its keys and the coupling's required connections (the FMU's
    own variables are checked by open_plant_fmu)."""
    path = Path(path)
    data = read_toml(path, FmuError, "FMU mapping file")
    where = str(path)
    known = {"schema", "version", "coupling", "inputs", "outputs", "parameters", "settings"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise FmuError(f"{where}: unknown key(s) {', '.join(unknown)}; expected {', '.join(sorted(known))}")
    if data.get("schema") != SCHEMA or data.get("version") != SCHEMA_VERSION:
        raise FmuError(f"{where}: schema {data.get('schema')!r} version {data.get('version')!r}: expected "
                       f"schema = {SCHEMA!r}, version = {SCHEMA_VERSION}")
    coupling = data.get("coupling")
    allowed = ("bench_damper",) if mode == "bench" else ("whole_plant", "vehicle_only")
    if coupling not in allowed:
        raise FmuError(f"{where}: coupling = {coupling!r}: expected one of {', '.join(allowed)} in the {mode} mode")
    tables = {}
    for key in ("inputs", "outputs", "parameters", "settings"):
        t = data.get(key, {})
        if not isinstance(t, dict):
            raise FmuError(f"{where}: [{key}] must be a table of FMU variable = value")
        tables[key] = t
    sources = INPUT_SOURCES[coupling]
    for var, src in tables["inputs"].items():
        if src not in sources:
            raise FmuError(f"{where}: [inputs].{var} = {src!r}: expected one of {', '.join(sources)} "
                           f"(coupling {coupling})")
    targets = OUTPUT_TARGETS[coupling]
    seen: dict[str, str] = {}
    for var, col in tables["outputs"].items():
        if col not in targets:
            raise FmuError(f"{where}: [outputs].{var} = {col!r}: expected one of {', '.join(targets)} "
                           f"(coupling {coupling})")
        if col in seen:
            raise FmuError(f"{where}: [outputs].{var} and [outputs].{seen[col]} both fill {col!r}")
        seen[col] = var
    for var, value in tables["parameters"].items():
        if isinstance(value, (dict, list)):
            raise FmuError(f"{where}: [parameters].{var}: expected a number, boolean or string")
    for var, name in tables["settings"].items():
        if name not in SETTINGS and name not in PARAM_SETTINGS:
            raise FmuError(f"{where}: [settings].{var} = {name!r}: expected one of {', '.join(SETTINGS)} or "
                           f"params.SECTION.FIELD of the parameter set (e.g. params.quarter_car.sprung_mass_kg)")
    m = FmuMapping(coupling, dict(tables["inputs"]), dict(tables["outputs"]), dict(tables["parameters"]), where,
                   dict(tables["settings"]))
    _check_required(m)
    return m


def _check_required(m: FmuMapping) -> None:
    fed = set(m.inputs.values())
    for options in REQUIRED_INPUTS[m.coupling]:
        if not fed.intersection(options):
            raise FmuError(f"{m.source}: coupling {m.coupling} needs an FMU input fed with "
                           f"{' or '.join(options)}; none is in [inputs]")
    filled = set(m.outputs.values())
    missing = [c for c in REQUIRED_OUTPUTS[m.coupling] if c not in filled]
    if missing:
        raise FmuError(f"{m.source}: coupling {m.coupling} needs FMU outputs for {', '.join(missing)} "
                       f"(what the sensor model reads); none is in [outputs]")


def mapping_by_names(variables: Mapping[str, Any], mode: str, fmu: str) -> FmuMapping:
    """The identity mapping of an FMU's own variable names (module docstring)."""
    ins = {v.name for v in variables.values() if v.causality == "input"}
    pars = {v.name for v in variables.values() if v.causality == "parameter"}
    outs = {v.name for v in variables.values() if v.causality == "output"}
    if mode == "bench":
        coupling = "bench_damper"
    else:
        coupling = "vehicle_only" if "damper_force_n" in ins else "whole_plant"
    m = FmuMapping(coupling, {n: n for n in sorted(ins) if n in INPUT_SOURCES[coupling]},
                   {n: n for n in sorted(outs) if n in OUTPUT_TARGETS[coupling]},
                   source=f"{fmu} (no --fmu-map: its variables by their names)",
                   settings={**{n: n for n in sorted(pars) if n in SETTINGS},
                             **{n: f"params.{n}" for n in sorted(pars) if f"params.{n}" in PARAM_SETTINGS}})
    try:
        _check_required(m)
    except FmuError as exc:
        raise FmuError(f"{exc}; give --fmu-map MAP.toml to connect variables of other names") from None
    return m


def param_settings(params: ParamSet) -> dict[str, Any]:
    """The parameter set as settings: params.SECTION.FIELD -> value."""
    d = params.to_dict()
    return {f"params.{section}.{name}": value for section in SECTIONS for name, value in d[section].items()}
