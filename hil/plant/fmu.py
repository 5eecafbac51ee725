"""An FMU as the plant: a co-simulation FMU (FMI 2.0 or 3.0, run through fmpy) stepped once
per control period in place of plant_sim's equations (`--plant-fmu FILE.fmu [--fmu-map
MAP.toml]`, docs/fmi.md). The couplings and the mapping file are hil.plant.fmu_map's.

`open_plant_fmu` reads, validates and checks the FMU against its mapping before the run (exit
2 naming the FMU and the variable: a file that is no FMU, no co-simulation interface, no
binary for this platform, a variable that is missing or of the wrong causality or type);
`FmuPlant` (road mode) and `FmuBenchPlant` (bench mode) step it with ScalarPlant's and
BenchPlant's interfaces, so the plant process around them stays as it is. A call the FMU
fails mid-run raises FmuRunError naming the FMU, the call, the time and what the FMU logged.
"""

from __future__ import annotations

import atexit
import collections
import ctypes
import math
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, NoReturn

from hil.plant.fmu_map import (
    FMI_TYPES,
    INPUT_SOURCES,
    FmuError,
    FmuMapping,
    load_mapping,
    mapping_by_names,
    param_settings,
)
from plant_sim.actuator import NativeActuator
from plant_sim.params import ParamSet
from plant_sim.plant import OUTPUT_FIELDS, PlantOutputs, outputs_from_values
from plant_sim.road import Road

__all__ = ["FmuBenchPlant", "FmuError", "FmuPlant", "FmuRunError", "PlantFmu", "add_fmu_arguments", "fmu_from_args",
           "free_instance", "open_plant_fmu"]


class FmuRunError(FmuError):
    """A call of the plant FMU failed (instantiate, initialisation, doStep, a get or set)."""


class _Vars:
    """Batched get/set of one FMI type family on an fmpy slave (FMI 2.0 or 3.0)."""

    def __init__(self, slave, version: str) -> None:
        self.slave = slave
        three = version.startswith("3")
        self.set = {"string": slave.setString, "real": slave.setFloat64 if three else slave.setReal,
                    "integer": slave.setInt32 if three else slave.setInteger,
                    "boolean": slave.setBoolean}
        self.get = {"real": slave.getFloat64 if three else slave.getReal,
                    "integer": slave.getInt32 if three else slave.getInteger,
                    "boolean": slave.getBoolean}


@dataclass
class PlantFmu:
    """An opened, checked plant FMU: `instance()` gives a fresh initialised slave."""
    path: Path
    mapping: FmuMapping
    version: str
    model_name: str
    guid: str
    model_identifier: str
    unzipdir: str
    variables: dict
    can_reset: bool
    # the FMU's own log messages (its logger callback; each also on stderr): the last ones go
    # into the error of a failing call
    messages: collections.deque = field(default_factory=lambda: collections.deque(maxlen=4))

    def said(self) -> str:
        return f"; the FMU said: {' | '.join(self.messages)}" if self.messages else ""

    def _log(self, status: int, category: bytes | None, message: bytes | None) -> None:
        label = ("ok", "warning", "discard", "error", "fatal", "pending")[status] if 0 <= status < 6 else str(status)
        text = (message or b"").decode("utf-8", "replace")
        if status >= 1:
            self.messages.append(f"[{label}] {text}")
        print(f"plant_server: {self.path.name}: [{label}] {text}", file=sys.stderr, flush=True)

    def close(self) -> None:
        shutil.rmtree(self.unzipdir, ignore_errors=True)

    def vr(self, name: str) -> int:
        return self.variables[name].valueReference

    def kind(self, name: str) -> str:
        t = self.variables[name].type
        return next(k for k, names in FMI_TYPES.items() if t in names)

    def describe(self) -> dict:
        return {"fmu": str(self.path), "fmi_version": self.version, "model": self.model_name,
                "coupling": self.mapping.coupling, "mapping": self.mapping.source,
                "inputs": dict(self.mapping.inputs), "outputs": dict(self.mapping.outputs)}

    def instance(self, stop_time_s: float | None = None, settings: Mapping[str, Any] | None = None):
        """A new instance, parameters and the given settings (SETTINGS name -> value; None:
        not given, the FMU's start value stands) set, initialised at t = 0 (FmuRunError if the
        FMU refuses)."""
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave
        three = self.version.startswith("3")
        cls = FMU3Slave if three else FMU2Slave
        what = "instantiate"
        _LOADED[0] = True
        try:
            slave = cls(guid=self.guid, unzipDirectory=self.unzipdir, modelIdentifier=self.model_identifier,
                        instanceName="plant")
            if three:
                slave.instantiate(logMessage=lambda env, status, category, message: self._log(status, category,
                                                                                             message))
            else:
                slave.instantiate(callbacks=self._fmi2_callbacks(slave))
            vars_ = _Vars(slave, self.version)
            given = {var: settings[name] for var, name in self.mapping.settings.items()
                     if settings and settings.get(name) is not None}
            for name, value in {**self.mapping.parameters, **given}.items():
                what = f"set parameter {name!r}"
                k = self.kind(name)
                cast = {"real": float, "integer": int, "string": str, "boolean": bool}[k]
                vars_.set[k]([self.vr(name)], [cast(value)])
            what = "enter initialisation mode"
            if self.version.startswith("3"):
                slave.enterInitializationMode(startTime=0.0, stopTime=stop_time_s)
            else:
                slave.setupExperiment(startTime=0.0, stopTime=stop_time_s)
                slave.enterInitializationMode()
            what = "exit initialisation mode"
            slave.exitInitializationMode()
        except Exception as exc:  # fmpy raises FMICallException, or Exception on instantiate
            raise FmuRunError(f"{self.path}: {what} failed: {exc}{self.said()}") from None
        return slave, vars_

    def _fmi2_callbacks(self, slave):
        """fmpy's FMI 2.0 callbacks with our logger (stderr, kept for the error), held on the slave."""
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )
        from fmpy.logging import addLoggerProxy
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(lambda comp, name, status, category, message:
                                           self._log(status, category, message))
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(cb))
        slave._eha_callbacks = cb   # the C side keeps the pointer: the Python object must live as long
        return cb


def open_plant_fmu(path: str | Path, mapping_path: str | Path | None = None, mode: str = "road") -> PlantFmu:
    """Read, validate and check a plant FMU against its mapping (FmuError, exit 2, naming the
    file and the variable); the FMU is extracted to a temporary directory (PlantFmu.close)."""
    from fmpy import extract
    from fmpy.model_description import read_model_description
    path = Path(path)
    if not path.is_file():
        raise FmuError(f"--plant-fmu {path}: no such file")
    mapping = load_mapping(mapping_path, mode) if mapping_path is not None else None
    try:
        md = read_model_description(str(path), validate=True)
    except Exception as exc:  # not a zip, no modelDescription.xml, schema errors
        raise FmuError(f"{path}: not a valid FMU: {exc}") from None
    if not (md.fmiVersion.startswith("2.") or md.fmiVersion.startswith("3.")):
        raise FmuError(f"{path}: FMI {md.fmiVersion}: expected FMI 2.0 or 3.0")
    if md.coSimulation is None:
        raise FmuError(f"{path}: model {md.modelName!r} has no co-simulation interface (model exchange only); "
                       f"expected a co-simulation FMU")
    variables = {v.name: v for v in md.modelVariables}
    if mapping is None:
        mapping = mapping_by_names(variables, mode, str(path))
    _check_variables(path, mapping, variables)
    unzipdir = tempfile.mkdtemp(prefix="eha-plant-fmu-")
    try:
        extract(str(path), unzipdir)
    except Exception as exc:
        shutil.rmtree(unzipdir, ignore_errors=True)
        raise FmuError(f"{path}: cannot extract: {exc}") from None
    fmu = PlantFmu(path, mapping, md.fmiVersion, md.modelName, md.guid if md.guid else md.instantiationToken,
                   md.coSimulation.modelIdentifier, unzipdir, variables,
                   bool(getattr(md.coSimulation, "canGetAndSetFMUState", False)))
    atexit.register(fmu.close)   # the extracted copy goes with the process, however it ends
    try:   # an instance now: a missing binary or a refusing initialisation is exit 2, before the run
        slave, _ = fmu.instance()
        free_instance(slave)
    except Exception as exc:
        fmu.close()
        text = str(exc)
        raise FmuError(text if text.startswith(str(path)) else f"{path}: {text}") from None
    return fmu


# whether this process loaded an FMU's shared library (PlantFmu.instance): then it ends through
# end_process
_LOADED = [False]


def end_process(code: int) -> NoReturn:
    """The end of a process (the plant process, `eha cosim`) with `code`. Where it loaded an FMU's
    library, the exit handlers of Python run (the extracted copies go, files are closed) and the
    process ends without the interpreter's own finalisation: pythonfmu's library (our plant FMU,
    `eha export-fmu plant`) holds objects of the interpreter it embeds and frees them from the
    C++ runtime's exit handlers after Python is gone, which now and then corrupts the heap and
    aborts the process after its work is done ("corrupted double-linked list", exit 134; the
    open NTNU-IHB/PythonFMU#228)."""
    if not _LOADED[0]:
        raise SystemExit(code)
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def free_instance(slave) -> None:
    """Terminate and free an fmpy slave's instance, its shared library left loaded. fmpy's
    freeInstance also unloads the library (dlclose); a library that made objects in this
    interpreter (pythonfmu's embeds the host's Python) must not go while the interpreter lives:
    it goes with the process. A failed FMU may refuse to terminate: its instance is freed anyway."""
    try:
        slave.terminate()
    except Exception:  # noqa: BLE001
        pass
    try:
        free = slave.fmi3FreeInstance if hasattr(slave, "fmi3FreeInstance") else slave.fmi2FreeInstance
        free(slave.component)
    except Exception:  # noqa: BLE001
        pass


def _check_variables(path: Path, m: FmuMapping, variables: Mapping[str, Any]) -> None:
    def need(var: str, where: str, causalities: tuple[str, ...], kind: str | None) -> None:
        v = variables.get(var)
        if v is None:
            raise FmuError(f"{path}: {m.source} [{where}] names variable {var!r}, which the FMU does not have")
        if v.causality not in causalities:
            raise FmuError(f"{path}: variable {var!r} has causality {v.causality!r}: expected "
                           f"{' or '.join(causalities)} for [{where}]")
        real_gate = kind == "boolean" and v.type in FMI_TYPES["real"]   # a gate into a Real input: 0.0 / 1.0
        if kind is not None and v.type not in FMI_TYPES[kind] and not real_gate:
            raise FmuError(f"{path}: variable {var!r} is of type {v.type}: expected {kind} "
                           f"({'/'.join(FMI_TYPES[kind])}) for [{where}] {m.inputs.get(var, m.outputs.get(var))}")

    sources = INPUT_SOURCES[m.coupling]
    for var, src in m.inputs.items():
        need(var, "inputs", ("input",), sources[src])
    for var in m.outputs:
        need(var, "outputs", ("output",), "real")
    for var in m.settings:
        need(var, "settings", ("parameter", "input"), None)
    for var, value in m.parameters.items():
        need(var, "parameters", ("parameter", "input"), None)
        kind = next(k for k, names in FMI_TYPES.items() if variables[var].type in names) \
            if any(variables[var].type in n for n in FMI_TYPES.values()) else None
        ok = (kind == "real" and isinstance(value, (int, float)) and not isinstance(value, bool)) or \
             (kind == "integer" and isinstance(value, int) and not isinstance(value, bool)) or \
             (kind == "boolean" and isinstance(value, bool)) or (kind == "string" and isinstance(value, str))
        if not ok:
            raise FmuError(f"{path}: [parameters].{var} = {value!r}: the FMU's variable is of type "
                           f"{variables[var].type}")


_POS = {name: i for i, name in enumerate(OUTPUT_FIELDS)}



class FmuPlant:
    """The plant process's plant stepped by an FMU: ScalarPlant's per-period interface
    (`advance(R, gate_a, gate_b)`, `output_values` in OUTPUT_FIELDS order, `outputs`,
    `supercap_bank_v`). A field nothing fills is None (an empty truth-file cell)."""

    def __init__(self, fmu: PlantFmu, params: ParamSet, road: Road, *, control_period_s: float,
                 code_of_r: Mapping[float, int], supercap_initial_v: float | None = None) -> None:
        self.fmu = fmu
        self.road = road
        self.period = float(control_period_s)
        self.code_of_r = code_of_r
        m = fmu.mapping
        self.coupling = m.coupling
        self.actuator = NativeActuator(params, self.period, supercap_initial_v) if m.coupling == "vehicle_only" \
            else None
        self.slave, self._vars = fmu.instance(stop_time_s=road.duration_s, settings={
            "supercap_initial_v": supercap_initial_v, "control_period_s": self.period, **param_settings(params)})
        self._k = 0
        self._in = [(fmu.vr(var), fmu.kind(var), src) for var, src in m.inputs.items()]
        out_real = [(fmu.vr(var), col) for var, col in m.outputs.items()]
        self._out_vrs = [vr for vr, _ in out_real]
        self._out_cols = [col for _, col in out_real]
        self._integrate_d = m.coupling == "vehicle_only" and "suspension_deflection_m" not in m.filled()
        vals: list = [None] * len(OUTPUT_FIELDS)
        vals[_POS["time_s"]] = 0.0
        vals[_POS["road_displacement_m"]] = float(road.z_m[0])
        self._bank_v: float | None = None
        if self.actuator is not None:
            a = self.actuator
            for col, v in (("generator_current_a", 0.0), ("generator_emf_v", 0.0), ("regen_power_w", 0.0),
                           ("actuator_force_n", 0.0), ("supercap_voltage_v", a.supercap_v),
                           ("battery_voltage_v", a.battery_ocv_v), ("battery_soc", a.battery_soc),
                           ("supercap_current_a", 0.0), ("battery_current_a", 0.0)):
                vals[_POS[col]] = v
            self._bank_v = a.supercap_v
        self._fill(vals, self._get_outputs())
        if self._integrate_d:
            vals[_POS["suspension_deflection_m"]] = 0.0
        self.output_values = tuple(vals)
        self._outputs: PlantOutputs | None = None

    # -- FMU calls, each failure named -----------------------------------------------------
    def _call(self, what: str, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:
            raise FmuRunError(f"{self.fmu.path}: {what} failed at t = {self._k * self.period:.3f} s: {exc}"
                              f"{self.fmu.said()}") from None

    def _get_outputs(self) -> list[float]:
        if not self._out_vrs:
            return []
        values = self._call("get outputs " + ", ".join(self.fmu.mapping.outputs), self._vars.get["real"],
                            self._out_vrs)
        for col, v in zip(self._out_cols, values):
            if not math.isfinite(v):
                var = next(k for k, c in self.fmu.mapping.outputs.items() if c == col)
                raise FmuRunError(f"{self.fmu.path}: output {var!r} ({col}) = {v!r} at t = "
                                  f"{self._k * self.period:.3f} s: expected a finite number")
        return list(values)

    def _fill(self, vals: list, values: list[float]) -> None:
        for col, v in zip(self._out_cols, values):
            if col == "supercap_bank_v":
                self._bank_v = float(v)
            else:
                vals[_POS[col]] = float(v)

    def _set_inputs(self, feed: Mapping[str, Any]) -> None:
        for vr, kind, src in self._in:
            value = feed[src]
            setter = self._vars.set[kind]
            v = float(value) if kind == "real" else (int(value) if kind == "integer" else bool(value))
            self._call(f"set input of {src}", setter, [vr], [v])

    # -- the period ------------------------------------------------------------------------
    @property
    def supercap_bank_v(self) -> float | None:
        return self._bank_v

    @property
    def outputs(self) -> PlantOutputs:
        o = self._outputs
        if o is None:
            o = self._outputs = outputs_from_values(self.output_values)
        return o

    def advance(self, load_resistance_ohm: float, gate_a: bool, gate_b: bool) -> None:
        road, period = self.road, self.period
        t0 = self._k * period
        kr = road.index(float(t0))
        feed: dict[str, Any] = {"road_velocity_m_s": float(road.zdot_m_s[kr]), "road_displacement_m":
                                float(road.z_m[kr]), "load_resistance_ohm": load_resistance_ohm,
                                "digipot_code": self.code_of_r[load_resistance_ohm], "gate_a": gate_a,
                                "gate_b": gate_b}
        prev = self.output_values
        act = None
        if self.actuator is not None:
            v0 = prev[_POS["suspension_velocity_m_s"]]
            act = self.actuator.period(v0, load_resistance_ohm, gate_a, gate_b)
            feed["damper_force_n"] = act[0]
        self._set_inputs(feed)
        self._call(f"doStep({t0:.6f}, {period:g})", self._step, t0, period)
        self._k += 1
        t1 = self._k * period
        vals = list(prev)
        self._fill(vals, self._get_outputs())
        vals[_POS["time_s"]] = t1
        vals[_POS["road_displacement_m"]] = float(road.z_m[road.index(float(t1))])
        vals[_POS["load_resistance_ohm"]] = load_resistance_ohm
        vals[_POS["gate_a"]] = gate_a
        vals[_POS["gate_b"]] = gate_b
        if act is not None:
            f, i, emf, p, vc_term, vb_term, soc, i_cap, i_batt, loaded = act
            for col, v in (("actuator_force_n", f), ("generator_current_a", i), ("generator_emf_v", emf),
                           ("regen_power_w", p), ("supercap_voltage_v", vc_term), ("battery_voltage_v", vb_term),
                           ("battery_soc", soc), ("supercap_current_a", i_cap), ("battery_current_a", i_batt),
                           ("generator_loaded", loaded)):
                vals[_POS[col]] = v
            self._bank_v = self.actuator.supercap_v
            if self._integrate_d:
                d = prev[_POS["suspension_deflection_m"]]
                vals[_POS["suspension_deflection_m"]] = d + 0.5 * period * (
                    prev[_POS["suspension_velocity_m_s"]] + vals[_POS["suspension_velocity_m_s"]])
        self.output_values = tuple(vals)
        self._outputs = None

    def _step(self, t0: float, h: float) -> None:
        r = self.slave.doStep(currentCommunicationPoint=t0, communicationStepSize=h)
        if isinstance(r, tuple) and len(r) == 4 and r[1]:   # FMI 3.0: terminateSimulation
            raise FmuRunError("the FMU asked to terminate the simulation")

    def close(self) -> None:
        free_instance(self.slave)


class FmuBenchPlant:
    """The bench mode's rig with an FMU as the damper (coupling bench_damper): BenchPlant's
    interface (`step()` -> BenchSample, `set_load_resistance`, `done`, `n_samples`). Sample k
    is the FMU's output at t_k = k dt: a doStep over [t_(k-1), t_k) with the table's motion
    and the load of t_(k-1) held, then the motion of t_k and the load set (an output with
    direct feedthrough, a spring or a viscous force, reads them) and the outputs read; sample
    0: the outputs after initialisation with the motion at 0 set. The displacement is the
    table's own unless the FMU returns displacement_m."""

    def __init__(self, fmu: PlantFmu, params: ParamSet, segments, *, sample_period_s: float,
                 load_resistance_ohm: float,
                 code_of_r: Mapping[float, int]) -> None:
        from plant_sim.bench import imposed_motion
        self._motion = imposed_motion
        self.fmu = fmu
        self.segments = tuple(segments)
        self.dt = float(sample_period_s)
        self.duration_s = sum(s.duration_s for s in self.segments)
        self.n_samples = int(math.floor(self.duration_s / self.dt + 1e-9))
        self.code_of_r = code_of_r
        self.load_resistance_ohm = float(load_resistance_ohm)
        self.slave, self._vars = fmu.instance(stop_time_s=self.duration_s,
                                              settings={"control_period_s": self.dt, **param_settings(params)})
        self._in = [(fmu.vr(var), fmu.kind(var), src) for var, src in fmu.mapping.inputs.items()]
        self._out = {col: fmu.vr(var) for var, col in fmu.mapping.outputs.items()}
        self._k = 0

    @property
    def done(self) -> bool:
        return self._k >= self.n_samples

    def set_load_resistance(self, load_resistance_ohm: float) -> None:
        self.load_resistance_ohm = float(load_resistance_ohm)

    def _call(self, what: str, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:
            raise FmuRunError(f"{self.fmu.path}: {what} failed at t = {self._k * self.dt:.4f} s: {exc}"
                              f"{self.fmu.said()}") from None

    def _feed(self, t: float) -> None:
        x, v, _ = self._motion(self.segments, t)
        feed = {"table_displacement_m": x, "table_velocity_m_s": v, "load_resistance_ohm": self.load_resistance_ohm,
                "digipot_code": self.code_of_r[self.load_resistance_ohm]}
        for vr, kind, src in self._in:
            value = feed[src]
            v_ = float(value) if kind == "real" else (int(value) if kind == "integer" else bool(value))
            self._call(f"set input of {src}", self._vars.set[kind], [vr], [v_])

    def step(self):
        from plant_sim.bench import BenchSample
        k = self._k
        t = k * self.dt
        if k > 0:
            t_prev = (k - 1) * self.dt
            r = self._call(f"doStep({t_prev:.6f}, {self.dt:g})", self.slave.doStep, t_prev, self.dt)
            if isinstance(r, tuple) and len(r) == 4 and r[1]:
                raise FmuRunError(f"{self.fmu.path}: the FMU asked to terminate the simulation at t = {t:.4f} s")
        self._feed(t)
        cols = list(self._out)
        values = self._call("get outputs " + ", ".join(self.fmu.mapping.outputs), self._vars.get["real"],
                            [self._out[c] for c in cols])
        got = dict(zip(cols, values))
        for col, v in got.items():
            if not math.isfinite(v):
                raise FmuRunError(f"{self.fmu.path}: output for {col} = {v!r} at t = {t:.4f} s: expected a finite "
                                  f"number")
        x, v, a = self._motion(self.segments, t)
        self._k += 1
        return BenchSample(t, float(got.get("displacement_m", x)), v, a, float(got["force_n"]),
                           float(got["current_a"]), float("nan"))

    def close(self) -> None:
        free_instance(self.slave)


def add_fmu_arguments(ap) -> None:
    """--plant-fmu and --fmu-map, the same in the road and the bench mode."""
    ap.add_argument("--plant-fmu", default=None, metavar="FILE.fmu",
                    help="step this co-simulation FMU (FMI 2.0 / 3.0) as the plant, once per period (docs/fmi.md)")
    ap.add_argument("--fmu-map", default=None, metavar="MAP.toml",
                    help="the FMU's coupling and which variable is which (default: its variables by their names)")


def fmu_from_args(args, mode: str, substeps: int | None = None) -> PlantFmu | None:
    """The --plant-fmu / --fmu-map of a plant process's command line, opened and checked."""
    if args.fmu_map is not None and args.plant_fmu is None:
        raise FmuError("--fmu-map: only with --plant-fmu")
    if args.plant_fmu is not None and substeps is not None:
        raise FmuError("--substeps: not with --plant-fmu (the FMU integrates its own step)")
    return open_plant_fmu(args.plant_fmu, args.fmu_map, mode) if args.plant_fmu is not None else None
