"""Our actuator without our car: the EHA, the rectified generator loop and the storage of
plant_sim.plant.ScalarPlant, for a vehicle model that is not ours (the plant process's
vehicle-only FMU coupling, docs/fmi.md).

Per control period the vehicle model hands over the suspension velocity v = x2' - x1' at the
period's start; `NativeActuator.period(v, R, gate_a, gate_b)` returns the rod force the
vehicle is to apply over the period (on the sprung mass, + up; the opposite on the unsprung
mass) and the electrical side of the same period: generator current, EMF and regenerated
power at that v, and the storage advanced once with that power (storage.ScalarStorage, as
the scalar plant's fast path). The force of period k is thus the one of v at the end of
period k-1: a one-period (1 ms) coupling delay, against the tens of ms of the suspension's
modes.

What stays with the vehicle model: its masses, springs, any passive damping and the end
stops. The rotor's reflected mass (params.eha rotor inertia) is not added to the vehicle's
masses: the third-party model's masses are what they are. The stateful effects of
params.effects (backlash, oil column, sensor delay) need the piston's own motion, which the
coupling does not have: a set with any of them is refused (PlantInputError). Friction, force
offset and the rectifier drop are in the force law (eha.rod_force) and stay.
"""

from __future__ import annotations

import math

from plant_sim.eha import PlantCoefficients, electrical_damping, generator_current, generator_emf, rod_force
from plant_sim.params import ParamSet
from plant_sim.plant import PlantInputError
from plant_sim.storage import ScalarStorage, StorageCoefficients, battery_ocv, load_path

STATEFUL_EFFECTS = ("backlash_m", "oil_compressibility_n_per_m", "sensor_delay_s")


class NativeActuator:
    """NativeActuator(params, control_period_s, supercap_initial_v=None): the EHA and storage
    of `params`, one control period per `period()` call."""

    def __init__(self, params: ParamSet, control_period_s: float, supercap_initial_v: float | None = None) -> None:
        for name in STATEFUL_EFFECTS:
            value = getattr(params.effects, name)
            if value != 0.0:
                raise PlantInputError(f"{params.source}: [effects].{name} = {value}: not modelled with a vehicle "
                                      f"model of another tool (the coupling passes the suspension velocity only, "
                                      f"not the piston's motion); set it to 0")
        st = params.storage
        vc0 = st.supercap_initial_v if supercap_initial_v is None else supercap_initial_v
        if not (math.isfinite(vc0) and 0.0 <= vc0 <= st.supercap_max_v):
            raise PlantInputError(f"supercap_initial_v = {vc0!r}: expected 0 <= v <= supercap_max_v = "
                                  f"{st.supercap_max_v} V")
        self.params = params
        self.co = PlantCoefficients.from_params(params)
        self.sc = StorageCoefficients.from_params(st)
        self.control_period_s = float(control_period_s)
        self._store = ScalarStorage(self.sc, self.control_period_s)
        self.supercap_v = float(vc0)
        self.battery_soc = float(st.battery_initial_soc)

    @property
    def battery_ocv_v(self) -> float:
        return float(battery_ocv(self.battery_soc, self.sc))

    def force(self, v: float, r: float, gate_a: bool, gate_b: bool) -> float:
        """The rod force on the sprung mass (+ up) at suspension velocity v, R and the gates."""
        load = load_path(1.0 if gate_a else 0.0, 1.0 if gate_b else 0.0, self.sc.bypass)
        return float(rod_force(v, electrical_damping(r, load, self.co), self.co))

    def period(self, v: float, r: float, gate_a: bool, gate_b: bool) -> tuple:
        """One period at suspension velocity v (held), load R, the gates: (rod force N, generator
        current A (rectified, >= 0), EMF V (>= 0), regenerated power W, supercap terminal V,
        battery terminal V, battery SOC, supercap current A, battery current A, loaded)."""
        a, b = (1.0 if gate_a else 0.0), (1.0 if gate_b else 0.0)
        load = load_path(a, b, self.sc.bypass)
        co = self.co
        f = float(rod_force(v, electrical_damping(r, load, co), co))
        i = float(generator_current(v, r, load, co))
        p = i * i * co.r0
        vc, soc, vc_term, vb_term, i_cap, i_batt = self._store.step(self.supercap_v, self.battery_soc, p, a, b)
        self.supercap_v, self.battery_soc = vc, soc
        return (f, abs(i), abs(float(generator_emf(v, co))), p, vc_term, vb_term, soc, i_cap, i_batt, load > 0)
