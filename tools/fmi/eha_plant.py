"""The FMI 2.0 co-simulation slave of our plant (`eha export-fmu plant`, docs/fmi.md): this file
is the FMU's Python model (pythonfmu), with plant_sim and eha_common beside it in the FMU's
resources and the parameter set the FMU was exported with in resources/eha_plant_params.json.

Variables (names are the plant process's, so `--plant-fmu` needs no mapping file):
* parameters: every field of the parameter set as `section.field` (Real, Integer or String,
  start = the exported set's value), `control_period_s` (the communication step the plant
  expects), `substeps` (RK4 substeps per step), `supercap_initial_v`;
* inputs, held over a step: road_velocity_m_s (the road height's rate under the tyre, m/s),
  load_resistance_ohm (the generator's load R), gate_a, gate_b (MOSFET A and B);
* outputs after each step: the plant's physical outputs (OUTPUTS below; plant_sim.plant.PlantOutputs'
  fields of the same names) and supercap_bank_v (the bank's own voltage).

One doStep is one period of plant_sim.plant.ScalarPlant: the step size must be
control_period_s and the steps must follow each other from t = 0 (a step of another size, or
a plant error such as R out of range, is an fmi2Error with the reason in the log). The road's
displacement is not an input: it does not enter the dynamics (the states are deviations from
the static equilibrium, the tyre's deflection among them); a host that wants the tyre's
contact point integrates road_velocity_m_s itself.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from plant_sim.params import SECTIONS, params_from_dict
from plant_sim.plant import OUTPUT_FIELDS, ScalarPlant
from plant_sim.road import Road

PARAMS_FILE = "eha_plant_params.json"
#: the outputs, in this order (the truth file's columns the plant process fills from them)
OUTPUTS = ("sprung_acc_m_s2", "unsprung_acc_m_s2", "suspension_deflection_m", "suspension_velocity_m_s",
           "sprung_velocity_m_s", "unsprung_velocity_m_s", "tyre_deflection_m", "tyre_dynamic_force_n",
           "actuator_force_n", "generator_current_a", "generator_emf_v", "regen_power_w", "supercap_voltage_v",
           "battery_voltage_v", "battery_soc", "supercap_current_a", "battery_current_a")
_POS = {name: i for i, name in enumerate(OUTPUT_FIELDS)}
ROAD_BLOCK = 65536   # road samples the buffer grows by when no stop time was given


class eha_plant(Fmi2Slave):  # noqa: N801 (the FMU's model identifier is the class's module name)
    author = "eha-hil"
    description = ("Semi-active energy-regenerating EHA suspension: quarter car, EHA, generator, rectifier, "
                   "boost converters, supercap bank and battery (plant_sim.plant.ScalarPlant)")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        with open(Path(self.resources) / PARAMS_FILE, encoding="utf-8") as fh:
            exported = json.load(fh)
        self._base = exported["params"]
        self.modelName = "eha_plant"
        self._values: dict[str, object] = {}
        for section in SECTIONS:
            for name, value in self._base[section].items():
                self._register_param(f"{section}.{name}", value)
        self.control_period_s = float(exported["control_period_s"])
        self.substeps = int(exported["substeps"])
        self.supercap_initial_v = float(self._base["storage"]["supercap_initial_v"])
        for name, kind in (("control_period_s", Real), ("substeps", Integer), ("supercap_initial_v", Real)):
            self.register_variable(kind(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.road_velocity_m_s = 0.0
        self.load_resistance_ohm = float(exported["passive_resistance_ohm"])
        self.gate_a = False
        self.gate_b = False
        self.register_variable(Real("road_velocity_m_s", causality=Fmi2Causality.input,
                                    description="road height rate under the tyre over the step, m/s"))
        self.register_variable(Real("load_resistance_ohm", causality=Fmi2Causality.input,
                                    description="generator load resistance over the step, ohm"))
        for gate, what in (("gate_a", "MOSFET A (charge)"), ("gate_b", "MOSFET B (discharge)")):
            self.register_variable(Boolean(gate, causality=Fmi2Causality.input, variability=Fmi2Variability.discrete,
                                           description=what))
        self.plant: ScalarPlant | None = None
        self._stop_time: float | None = None
        self._k = 0
        for name in OUTPUTS:
            self.register_variable(Real(name, causality=Fmi2Causality.output, getter=self._output_getter(name)))
        self.register_variable(Real("supercap_bank_v", causality=Fmi2Causality.output,
                                    getter=lambda: self.plant.supercap_bank_v if self.plant is not None
                                    else self.supercap_initial_v))

    def to_xml(self, model_options=None):
        """pythonfmu's model description, with the outputs also listed as InitialUnknowns (FMI
        2.0 section 2.2.8: an output of initial "calculated" is one; fmpy's validation checks it)."""
        root = super().to_xml(model_options or {})
        from xml.etree.ElementTree import SubElement
        structure = root.find("ModelStructure")
        initial = SubElement(structure, "InitialUnknowns")
        for i, v in enumerate(self.vars.values()):
            if v.causality == Fmi2Causality.output:
                SubElement(initial, "Unknown", attrib={"index": str(i + 1)})
        return root

    def _register_param(self, name: str, value) -> None:
        self._values[name] = value
        kind = String if isinstance(value, str) else (Integer if isinstance(value, int) else Real)

        def get(n=name):
            return self._values[n]

        def put(v, n=name):
            self._values[n] = v

        self.register_variable(kind(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                    getter=get, setter=put), nested=False)

    def _output_getter(self, name: str):
        i = _POS[name]

        def get():
            if self.plant is None:
                return 0.0 if name != "supercap_voltage_v" else self.supercap_initial_v
            return float(self.plant.output_values[i])
        return get

    def setup_experiment(self, start_time, stop_time, tolerance):
        self._stop_time = stop_time

    def exit_initialization_mode(self):
        d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self._base.items()}
        for key, value in self._values.items():
            section, name = key.split(".", 1)
            d[section][name] = value
        params = params_from_dict(d, source="eha_plant.fmu")
        period = self.control_period_s
        n = ROAD_BLOCK if self._stop_time is None else int(math.ceil(self._stop_time / period)) + 2
        self.plant = ScalarPlant(params, self._road(n), control_period_s=period, substeps=int(self.substeps),
                                 supercap_initial_v=self.supercap_initial_v)
        self._k = 0

    def _road(self, n: int, old: Road | None = None) -> Road:
        t = np.arange(n, dtype=float) * self.control_period_s
        z, zdot = np.zeros(n), np.zeros(n)
        if old is not None:
            m = len(old.t_s)
            z[:m], zdot[:m] = old.z_m, old.zdot_m_s
        return Road(t_s=t, z_m=z, zdot_m_s=zdot, road_class="input", speed_m_s=0.0, seed=None,
                    dt_s=self.control_period_s, kind="fmu-input")

    def do_step(self, current_time, step_size):
        period = self.control_period_s
        if self.plant is None:
            self.log("doStep before initialisation", status=Fmi2Status.error)
            return False
        if abs(step_size - period) > 1e-12 * period:
            self.log(f"step size {step_size!r} s: this plant steps control_period_s = {period!r} s",
                     status=Fmi2Status.error)
            return False
        if abs(current_time - self._k * period) > 1e-6 * period:
            self.log(f"doStep at t = {current_time!r} s: expected the next step at {self._k * period!r} s",
                     status=Fmi2Status.error)
            return False
        road = self.plant.road
        if self._k + 1 >= len(road.t_s):
            self.plant.extend_road(self._road(len(road.t_s) + ROAD_BLOCK, road))
            road = self.plant.road
        road.zdot_m_s[self._k] = float(self.road_velocity_m_s)
        try:
            self.plant.advance(float(self.load_resistance_ohm), bool(self.gate_a), bool(self.gate_b))
        except Exception as exc:  # PlantInputError, SimulationDiverged: the step fails with the reason
            self.log(f"t = {current_time:.6f} s: {exc}", status=Fmi2Status.error)
            return False
        self._k += 1
        return True
