"""The scalar plant: one quarter car with its EHA, generator loop and storage, advanced one
control period at a time (what `hil.plant_server` wraps and the rig stands for).

Inputs per period are what the controller's outputs drive: the digipot resistance R and the
gate levels of MOSFET A and B (see plant_sim.storage for what each combination means; both
off = open circuit, the firmware's safe state). The mechanics use fixed-step RK4 with
`substeps` steps per period (plant_sim.quarter_car.rk4_step, the same integrator and force
law as the batch simulator); R, the gates and the road velocity are held over each substep.
The storage advances once per period with the period's mean regenerated power.

The per-substep work uses Python floats only (no numpy), so a 1 kHz real-time session has
time to spare.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant_sim.eha import (DIVERGENCE_BOUND, PlantCoefficients, SimulationDiverged, check_modelled_effects, electrical_damping, generator_current,
                           generator_emf, max_stable_step_s, rod_force)
from plant_sim.errors import InputError
from plant_sim.params import ParamSet
from plant_sim.quarter_car import accelerations, actuator_force, rk4_step
from plant_sim.road import Road
from plant_sim.storage import StorageCoefficients, battery_ocv, load_path, storage_step


class PlantInputError(InputError):
    """A value fed to the plant (resistance, period, initial voltage) is out of range."""


@dataclass(frozen=True)
class PlantOutputs:
    """Everything the plant shows after a control period (physical units; the sensor model
    turns some of these into ADC counts). Signs: + up, suspension + in extension."""
    time_s: float
    sprung_acc_m_s2: float
    unsprung_acc_m_s2: float
    suspension_deflection_m: float        # x2 - x1
    suspension_velocity_m_s: float        # x2' - x1'
    sprung_velocity_m_s: float
    unsprung_velocity_m_s: float
    tyre_deflection_m: float              # x1 - z
    tyre_dynamic_force_n: float           # kt (x1 - z)
    road_displacement_m: float
    actuator_force_n: float               # on the sprung mass, + up (incl. rotor inertia)
    generator_current_a: float            # rectified (DC side) loop current, >= 0
    generator_emf_v: float                # rectified EMF magnitude |ke n|, >= 0
    regen_power_w: float                  # I^2 R0
    supercap_voltage_v: float             # bank terminal voltage (what the ADC sees)
    battery_voltage_v: float              # battery terminal voltage
    battery_soc: float
    load_resistance_ohm: float            # R applied during the period just ended
    gate_a: bool
    gate_b: bool
    generator_loaded: bool                # the generator had a load path
    supercap_current_a: float             # + charging
    battery_current_a: float              # + charging


class ScalarPlant:
    """ScalarPlant(params, road, *, control_period_s=1e-3, substeps=10, supercap_initial_v=None).

    `step(load_resistance_ohm, gate_a, gate_b)` advances one control period and returns the
    new PlantOutputs; `outputs` is always the latest (before the first step: the initial
    rest state, generator idle, storage at its initial values). The car starts at rest at its
    static equilibrium (states are deviations from it) with the tyre on the road's first
    sample. Past the road's end the road holds its last value."""

    def __init__(self, params: ParamSet, road: Road, *, control_period_s: float = 1e-3,
                 substeps: int = 10, supercap_initial_v: float | None = None):
        if not (isinstance(control_period_s, (int, float)) and math.isfinite(control_period_s)
                and control_period_s > 0):
            raise PlantInputError(f"control_period_s = {control_period_s!r}: expected a finite number > 0 s")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise PlantInputError(f"substeps = {substeps!r}: expected an integer >= 1")
        st = params.storage
        vc0 = st.supercap_initial_v if supercap_initial_v is None else supercap_initial_v
        if not (isinstance(vc0, (int, float)) and math.isfinite(vc0) and 0 <= vc0 <= st.supercap_max_v):
            raise PlantInputError(f"supercap_initial_v = {vc0!r}: expected 0 <= v <= supercap_max_v = "
                                  f"{st.supercap_max_v} V")
        self.params = params
        self.road = road
        self.control_period_s = float(control_period_s)
        self.substeps = substeps
        check_modelled_effects(params, PlantInputError)
        self.co = PlantCoefficients.from_params(params)
        h_max = max_stable_step_s(self.co)
        if self.control_period_s / substeps > h_max:
            raise PlantInputError(f"control_period_s / substeps = {self.control_period_s / substeps:g} s: RK4 is "
                                  f"unstable above {h_max:.3g} s for this set; use substeps >= "
                                  f"{math.ceil(self.control_period_s / h_max)}")
        self.sc = StorageCoefficients.from_params(st)
        self._h = self.control_period_s / substeps
        self._k = 0
        self._x = (0.0, 0.0, 0.0, 0.0)          # x2-x1, x2', x1-z, x1'
        self._vc = float(vc0)
        self._soc = float(st.battery_initial_soc)
        self.outputs = PlantOutputs(
            time_s=0.0, sprung_acc_m_s2=0.0, unsprung_acc_m_s2=0.0, suspension_deflection_m=0.0,
            suspension_velocity_m_s=0.0, sprung_velocity_m_s=0.0, unsprung_velocity_m_s=0.0,
            tyre_deflection_m=0.0, tyre_dynamic_force_n=0.0, road_displacement_m=float(road.z_m[0]),
            actuator_force_n=0.0, generator_current_a=0.0, generator_emf_v=0.0, regen_power_w=0.0,
            supercap_voltage_v=self._vc, battery_voltage_v=float(battery_ocv(self._soc, self.sc)),
            battery_soc=self._soc, load_resistance_ohm=self.co.r_passive, gate_a=False, gate_b=False,
            generator_loaded=False, supercap_current_a=0.0, battery_current_a=0.0)

    @property
    def state(self) -> tuple[float, float, float, float]:
        """X = [x2-x1, x2', x1-z, x1'] (paper eq (2))."""
        return self._x

    def _zdot(self, t: float) -> float:
        road = self.road
        k = min(max(int(math.floor(t / road.dt_s + 1e-9)), 0), len(road.t_s) - 1)
        return float(road.zdot_m_s[k])

    def step(self, load_resistance_ohm: float, gate_a: bool, gate_b: bool) -> PlantOutputs:
        r = load_resistance_ohm
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) \
                or not 0.0 <= r <= self.co.r_max:
            raise PlantInputError(f"load_resistance_ohm = {r!r}: expected 0 <= R <= {self.co.r_max:g} ohm "
                                  f"(digipot full scale + wiper)")
        r = float(r)
        ga, gb = bool(gate_a), bool(gate_b)
        load = load_path(float(ga), float(gb), self.sc.bypass)
        co, h = self.co, self._h
        d, v2, e, v1 = self._x
        t0 = self._k * self.control_period_s
        e_reg = 0.0
        for j in range(self.substeps):
            d, v2, e, v1, p = rk4_step(d, v2, e, v1, self._zdot(t0 + j * h), r, load, h, co)
            e_reg += p * h
        if not max(abs(d), abs(v2), abs(e), abs(v1)) < DIVERGENCE_BOUND:   # also catches NaN
            raise SimulationDiverged(f"{self.params.source}: the plant's motion ran away at t = "
                                     f"{t0 + self.control_period_s:.3f} s (eha.form = {self.params.eha.form!r}; "
                                     f"the paper_literal C2 v^2 term pushes with the motion on rebound)")
        self._x = (d, v2, e, v1)
        self._k += 1
        t1 = self._k * self.control_period_s
        s = storage_step(self._vc, self._soc, e_reg / self.control_period_s, float(ga), float(gb),
                         self.control_period_s, self.sc)
        self._vc, self._soc = float(s.supercap_v), float(s.battery_soc)

        v = v2 - v1
        f_rod = rod_force(v, electrical_damping(r, load, co), co)
        a2, a1 = accelerations(d, v2, e, v1, f_rod, co)
        i = generator_current(v, r, load, co)
        z = float(self.road.z_m[self.road.index(t1)])
        self.outputs = PlantOutputs(
            time_s=t1, sprung_acc_m_s2=a2, unsprung_acc_m_s2=a1, suspension_deflection_m=d,
            suspension_velocity_m_s=v, sprung_velocity_m_s=v2, unsprung_velocity_m_s=v1,
            tyre_deflection_m=e, tyre_dynamic_force_n=co.kt * e, road_displacement_m=z,
            actuator_force_n=actuator_force(a2, a1, f_rod, co), generator_current_a=abs(i),
            generator_emf_v=abs(generator_emf(v, co)), regen_power_w=i * i * co.r0,
            supercap_voltage_v=float(s.supercap_terminal_v), battery_voltage_v=float(s.battery_terminal_v),
            battery_soc=self._soc, load_resistance_ohm=r, gate_a=ga, gate_b=gb,
            generator_loaded=load > 0, supercap_current_a=float(s.supercap_current_a),
            battery_current_a=float(s.battery_current_a))
        return self.outputs
