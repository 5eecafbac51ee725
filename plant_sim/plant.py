"""The scalar plant: one quarter car with its EHA, generator loop and storage, advanced one
control period at a time (what `hil.plant.server` wraps and the rig stands for).

Inputs per period are what the controller's outputs drive: the digipot resistance R and the
gate levels of MOSFET A and B (see plant_sim.storage for what each combination means; both
off = open circuit, the firmware's safe state). The mechanics use fixed-step RK4 with
`substeps` steps per period (plant_sim.quarter_car.rk4_step, the same integrator and force
law as the batch simulator); R, the gates and the road velocity are held over each substep.
The storage advances once per period with the period's mean regenerated power.

The per-substep work uses Python floats only (no numpy): a 1 kHz real-time session has time to spare.

Two implementations of the period, with bit-for-bit the same results:
* the general path (`fast=False`, and always with a stateful effect below): the shared laws
  as written, quarter_car.rk4_step per substep and storage.storage_step per period, the
  reference the batch simulator and the energy-balance tests also run;
* the fast path (default whenever backlash, oil column and sensor delay are off; friction,
  offset, rectifier drop, rotor inertia and either eha.form stay on it): the same expressions
  in the same order, written out in one function (RK4 unrolled, per-period constants such as
  c_e(R) computed once, as rk4_step computes them identically per substep; storage through
  storage.ScalarStorage). tests/plant_sim/test_plant_fast.py runs both side by side and
  asserts identical bits for every field of every period.

Per-period interface (what the HIL plant process calls, cheapest first):
* `advance(R, gate_a, gate_b) -> None`: one period, the same checks and errors as step(), no
  PlantOutputs built;
* `output_values`: the latest PlantOutputs' field values as a plain tuple in OUTPUT_FIELDS
  order (`output_index(names)` maps field names to positions once; SensorModel.adc_counts_of
  uses it);
* `outputs`: the latest PlantOutputs, built on first access after a period and cached;
* `step(R, gate_a, gate_b) -> PlantOutputs`: advance() then outputs.
tools.perf.plant times these (the bench figure).

The stateful extra effects of `params.effects` (plant_sim.effects; the batch simulator does
not model these):
* backlash_m: free play between the rod and the piston (effects.backlash_update /
  backlash_velocity on the suspension deflection): the damping path (pipeline + generator
  loop) moves with the piston, so after a reversal its force and the generator current are
  zero until the rod has crossed the gap; the seal effects (friction, offset) stay on the rod.
  The play's state advances once per substep.
* oil_compressibility_n_per_m: the oil column, a spring k between the rod (or what the play
  passes) and the piston: k (x_rod - x_p) = F_damper(v_p), F_damper the damping path's law
  (effects.DamperLaw, inverted). The column force and piston velocity are states advanced
  per substep by effects.oil_column_step (trapezoidal, stable however stiff the column); the
  mechanics' RK4 substep holds the column force of the substep's start (a one-substep lag,
  0.1 ms against the dynamics' tens of ms). The generator turns with the piston.
* sensor_delay_s: a measurement effect: the fields the sensors stand for, the accelerometers
  (sprung_acc_m_s2, unsprung_acc_m_s2), the force cell (actuator_force_n) and the current
  channel (generator_current_a), report their value round(delay / control period) periods
  ago (effects.SampleDelay); the state, the deflection (the displacement reference, as on the
  force-test rig) and the storage are not delayed.
The reflected rotor mass stays on the rod with backlash or an oil column (a first-order
approximation, as in effects.rod_force_record).

The module is over 600 lines because the fast path is written out (RK4 unrolled) beside the
general one on purpose: the two are kept in one file, side by side, to be read against each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from eha_common.errors import InputError
from plant_sim import effects as fx
from plant_sim.eha import (
    DIVERGENCE_BOUND,
    PlantCoefficients,
    SimulationDiverged,
    check_plant_effects,
    electrical_damping,
    generator_current,
    generator_emf,
    hydraulic_force,
    max_stable_step_s,
    rod_force,
    seal_force,
)
from plant_sim.params import ParamSet
from plant_sim.quarter_car import accelerations, accelerations_v, actuator_force, end_stop_force, rk4_step
from plant_sim.road import Road
from plant_sim.storage import ScalarStorage, StorageCoefficients, battery_ocv, load_path, storage_step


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


#: PlantOutputs' field names in order: the layout of ScalarPlant.output_values
OUTPUT_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(PlantOutputs))
_OUTPUT_POS = {name: i for i, name in enumerate(OUTPUT_FIELDS)}


def output_index(names) -> tuple[int, ...]:
    """Positions of the named PlantOutputs fields in ScalarPlant.output_values."""
    unknown = [n for n in names if n not in _OUTPUT_POS]
    if unknown:
        raise PlantInputError(f"unknown PlantOutputs field(s) {', '.join(map(repr, unknown))}; expected "
                              f"one of {', '.join(OUTPUT_FIELDS)}")
    return tuple(_OUTPUT_POS[n] for n in names)


def outputs_from_values(values) -> PlantOutputs:
    """PlantOutputs(*values) (values in OUTPUT_FIELDS order), equal to it field for field, at
    about half the cost: the frozen dataclass's __init__ sets every field through
    object.__setattr__, one call each; this fills the instance dict in one go. PlantOutputs
    has no __post_init__ to skip (the fast-path test checks the two build equal objects)."""
    o = object.__new__(PlantOutputs)
    o.__dict__.update(zip(OUTPUT_FIELDS, values))
    return o


class ScalarPlant:
    """ScalarPlant(params, road, *, control_period_s=1e-3, substeps=10, supercap_initial_v=None,
    fast=True).

    `step(load_resistance_ohm, gate_a, gate_b)` advances one control period and returns the
    new PlantOutputs; `advance(...)` does the same without building it. `outputs` is always
    the latest (before the first step: the initial rest state, generator idle, storage at its
    initial values) and `output_values` the same values as a tuple in OUTPUT_FIELDS order.
    The car starts at rest at its static equilibrium (states are deviations from it) with the
    tyre on the road's first sample. Past the road's end the road holds its last value.
    `fast=False` forces the general (reference) path (module docstring); `fast` tells which
    path runs.

    Parameters
    ----------
    params : ParamSet
        The parameter set (plant_sim.params.load_params).
    road : Road
        The road profile under the tyre, sampled at its own step.
    control_period_s : float
        The control period one step() spans, s.
    substeps : int
        RK4 steps per control period (>= 1).
    supercap_initial_v : float or None
        The bank's voltage at start; None: the parameter set's.
    fast : bool
        Whether the fast path may run (it runs only where the set allows it).

    Raises
    ------
    PlantInputError
        A bad period, substep count or initial voltage, or an effect the plant does not model.
    """

    def __init__(self, params: ParamSet, road: Road, *, control_period_s: float = 1e-3,
                 substeps: int = 10, supercap_initial_v: float | None = None, fast: bool = True):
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
        check_plant_effects(params, PlantInputError)
        self.co = PlantCoefficients.from_params(params)
        eff = params.effects
        self._gap = float(eff.backlash_m)
        self._k_oil = float(eff.oil_compressibility_n_per_m)
        self._stateful = self._gap != 0.0 or self._k_oil != 0.0
        self._engaged = 0.0                     # piston-side end of the play (centred at rest)
        self._col_force = 0.0                   # oil-column force (effects sign: + resists)
        self._u = 0.0                           # piston velocity
        self._delay_n = int(round(eff.sensor_delay_s / self.control_period_s))
        if eff.sensor_delay_s != 0.0 and self._delay_n == 0:
            raise PlantInputError(f"{params.source}: [effects].sensor_delay_s = {eff.sensor_delay_s}: below half a "
                                  f"control period ({self.control_period_s:g} s), the plant's sensor sample; "
                                  f"expected 0 or >= {0.5 * self.control_period_s:g} s")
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
        o = PlantOutputs(
            time_s=0.0, sprung_acc_m_s2=0.0, unsprung_acc_m_s2=0.0, suspension_deflection_m=0.0,
            suspension_velocity_m_s=0.0, sprung_velocity_m_s=0.0, unsprung_velocity_m_s=0.0,
            tyre_deflection_m=0.0, tyre_dynamic_force_n=0.0, road_displacement_m=float(road.z_m[0]),
            actuator_force_n=0.0, generator_current_a=0.0, generator_emf_v=0.0, regen_power_w=0.0,
            supercap_voltage_v=self._vc, battery_voltage_v=float(battery_ocv(self._soc, self.sc)),
            battery_soc=self._soc, load_resistance_ohm=self.co.r_passive, gate_a=False, gate_b=False,
            generator_loaded=False, supercap_current_a=0.0, battery_current_a=0.0)
        self._outputs: PlantOutputs | None = o
        self.output_values: tuple = tuple(getattr(o, name) for name in OUTPUT_FIELDS)
        self._delay = fx.SampleDelay(self._delay_n, (o.sprung_acc_m_s2, o.unsprung_acc_m_s2, o.actuator_force_n,
                                                     o.generator_current_a)) if self._delay_n else None
        self.fast = bool(fast) and not self._stateful and self._delay is None
        if self.fast:
            self._init_fast()

    @property
    def state(self) -> tuple[float, float, float, float]:
        """X = [x2-x1, x2', x1-z, x1'] (paper eq (2))."""
        return self._x

    @property
    def supercap_bank_v(self) -> float:
        """The bank's own (capacitance) voltage after the last period (outputs: the terminal's)."""
        return self._vc

    @property
    def outputs(self) -> PlantOutputs:
        """The latest PlantOutputs (built from output_values on first access, then cached)."""
        o = self._outputs
        if o is None:
            o = self._outputs = outputs_from_values(self.output_values)
        return o

    def extend_road(self, road: Road) -> None:
        """Go on over `road`, a longer record of the same road (the same step, the same samples
        wherever this one has them): a road that arrives one period at a time (the plant as
        an FMU, docs/fmi.md) is handed over in growing records without restarting the plant."""
        if road.dt_s != self.road.dt_s or len(road.t_s) < len(self.road.t_s):
            raise PlantInputError(f"extend_road: a record of step {road.dt_s} s and >= {len(self.road.t_s)} samples "
                                  f"expected, got step {road.dt_s} s, {len(road.t_s)} samples")
        self.road = road
        if self.fast:
            self._zdot_mv = memoryview(np.ascontiguousarray(road.zdot_m_s, dtype=float))
            self._z_mv = memoryview(np.ascontiguousarray(road.z_m, dtype=float))
            self._road_last = len(road.t_s) - 1

    def _zdot(self, t: float) -> float:
        return float(self.road.zdot_m_s[self.road.index(t)])

    def step(self, load_resistance_ohm: float, gate_a: bool, gate_b: bool) -> PlantOutputs:
        """One control period (advance(), then the outputs).

        Parameters
        ----------
        load_resistance_ohm : float
            The generator's external load R over the period, ohm (0 .. R_max).
        gate_a, gate_b : bool
            The MOSFET A (charge) and B (discharge) gate levels over the period.

        Returns
        -------
        PlantOutputs
            The plant's state and measurements at the period's end.

        Raises
        ------
        PlantInputError
            R outside 0 .. R_max or not finite.
        SimulationDivergedError
            The motion ran away; the state is left at the period's start.
        """
        self.advance(load_resistance_ohm, gate_a, gate_b)
        return self.outputs

    def advance(self, load_resistance_ohm: float, gate_a: bool, gate_b: bool) -> None:
        """One control period with R and the gate levels held; updates the state,
        output_values and (lazily) outputs.

        Parameters
        ----------
        load_resistance_ohm : float
            The generator's external load R, ohm (0 .. R_max).
        gate_a, gate_b : bool
            The MOSFET gate levels.

        Returns
        -------
        None

        Raises
        ------
        PlantInputError
            R outside 0 .. R_max or not finite.
        SimulationDivergedError
            The motion ran away; the state is left at the period's start.
        """
        r = load_resistance_ohm
        if not (type(r) is float and 0.0 <= r <= self.co.r_max):    # the common case, decided fast
            if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) \
                    or not 0.0 <= r <= self.co.r_max:
                raise PlantInputError(f"load_resistance_ohm = {r!r}: expected 0 <= R <= {self.co.r_max:g} ohm "
                                      f"(digipot full scale + wiper)")
            r = float(r)
        if self.fast:
            self._advance_fast(r, bool(gate_a), bool(gate_b))
        else:
            self._advance_general(r, bool(gate_a), bool(gate_b))
        self._outputs = None

    def _diverged(self, t0: float) -> SimulationDiverged:
        return SimulationDiverged(f"{self.params.source}: the plant's motion ran away at t = "
                                  f"{t0 + self.control_period_s:.3f} s (eha.form = {self.params.eha.form!r}; "
                                  f"the paper_literal C2 v^2 term pushes with the motion on rebound)")

    def _advance_general(self, r: float, ga: bool, gb: bool) -> None:
        """The period through the shared laws as written (the reference; module docstring)."""
        load = load_path(float(ga), float(gb), self.sc.bypass)
        co, h = self.co, self._h
        d, v2, e, v1 = self._x
        t0 = self._k * self.control_period_s
        e_reg = 0.0
        if self._stateful:
            d, v2, e, v1, e_reg = self._substeps_with_effects(d, v2, e, v1, t0, r, load)
        else:
            for j in range(self.substeps):
                d, v2, e, v1, p = rk4_step(d, v2, e, v1, self._zdot(t0 + j * h), r, load, h, co)
                e_reg += p * h
        if not max(abs(d), abs(v2), abs(e), abs(v1)) < DIVERGENCE_BOUND:   # also catches NaN
            raise self._diverged(t0)
        self._x = (d, v2, e, v1)
        self._k += 1
        t1 = self._k * self.control_period_s
        s = storage_step(self._vc, self._soc, e_reg / self.control_period_s, float(ga), float(gb),
                         self.control_period_s, self.sc)
        self._vc, self._soc = float(s.supercap_v), float(s.battery_soc)

        v = v2 - v1
        c_e = electrical_damping(r, load, co)
        if self._stateful:
            f_rod = self._rod_force_with_effects(d, v, c_e)
            u = self._piston_velocity(d, v)
        else:
            f_rod = rod_force(v, c_e, co)
            u = v
        a2, a1 = accelerations(d, v2, e, v1, f_rod, co)
        i = generator_current(u, r, load, co)
        f_act = actuator_force(a2, a1, f_rod, co)
        i_abs = abs(i)
        if self._delay is not None:
            a2, a1, f_act, i_abs = self._delay.push((a2, a1, f_act, i_abs))
        z = float(self.road.z_m[self.road.index(float(t1))])
        # PlantOutputs' field order (OUTPUT_FIELDS)
        self.output_values = (
            t1, a2, a1, d, v, v2, v1, e, co.kt * e, z, f_act, i_abs, abs(generator_emf(u, co)), i * i * co.r0,
            float(s.supercap_terminal_v), float(s.battery_terminal_v), self._soc, r, ga, gb, load > 0,
            float(s.supercap_current_a), float(s.battery_current_a))

    # --- the fast path (module docstring) ---------------------------------------------------

    def _init_fast(self) -> None:
        """Constants of the fast path, each the value the general path computes."""
        road = self.road
        # [gate_a][gate_b] -> load path (bools index tuples)
        self._load_of = tuple(tuple(load_path(float(a), float(b), self.sc.bypass) for b in (False, True))
                              for a in (False, True))
        co = self.co
        self._consts = (co.r0, co.r_winding, co.k_force, co.k_current, co.plain, co.neg_c2, co.ks, co.cs,
                        co.acc_s_g, co.acc_s_e, co.acc_u_g, co.acc_u_e, co.kt, co.reflected_mass, co.k_emf)
        # memoryviews index to Python floats (the same doubles as float(array[k])) without
        # numpy's per-item cost or a list's memory
        self._zdot_mv = memoryview(np.ascontiguousarray(road.zdot_m_s, dtype=float))
        self._z_mv = memoryview(np.ascontiguousarray(road.z_m, dtype=float))
        self._road_dt = road.dt_s
        self._road_last = len(road.t_s) - 1
        self._h2 = 0.5 * self._h
        self._h6 = self._h / 6.0
        self._store = ScalarStorage(self.sc, self.control_period_s)
        self._end_stop = lambda d, co=self.co: end_stop_force(d, co)   # the general path's law

    def _force_law(self, c_e: float, rt: float, load: float):
        """law(v) -> (f_rod, i) for a set that is not co.plain: eha.rod_force(v, c_e) and
        eha.generator_current(v, R, load) written out for floats, with this period's c_e,
        Rt = r + R + R0 and load path (the same operations in the same order)."""
        co = self.co
        nc2 = co.neg_c2
        literal = co.form != "consistent"
        fric, coulomb, smooth = co.has_friction, co.coulomb_n, fx.COULOMB_SMOOTHING_M_S
        offs, offset = co.has_offset, co.force_offset_n
        dead, vd = co.has_dead_band, co.dead_band_m_s
        lk, kc, lc2 = load * co.k_current, co.k_current, co.literal * co.c2_current
        tanh, copysign = math.tanh, math.copysign

        def law(v):
            f = nc2 * v * v if literal else nc2 * v * abs(v)         # eha.pipeline_force
            if fric:
                f = f - coulomb * tanh(v / smooth)                   # effects.coulomb_friction_force
            if offs:
                f = f - (v * 0.0 + offset)                           # effects.force_offset
            if dead:
                # effects.rectified_current(v, vd, 1.0): max(x, 0.0) is `0.0 if 0.0 > x else x`;
                # its final / 1.0 is exact and left out
                x = abs(v) - vd
                ev = copysign(0.0 if 0.0 > x else x, v)
            else:
                ev = v
            if literal:
                i = load * (kc * ev / rt + lc2 * v * v)
            else:
                i = lk * ev / rt
            return f - c_e * ev, i

        return law

    def _advance_fast(self, r: float, ga: bool, gb: bool) -> None:
        """_advance_general without stateful effects, written out: rk4_step's stages unrolled
        (k1..k4 of (x, p)), storage.ScalarStorage, the outputs' arithmetic. co.plain sets
        (consistent, no friction/offset/drop) get rod_force's plain law inline, the others
        _force_law's closure."""
        r0, r_winding, k_force, k_current, plain, nc2, ks, cs, sg, se, ug, ue, kt, m_j, k_emf = self._consts
        load = self._load_of[ga][gb]
        rt = r_winding + r + r0
        c_e = load * k_force / rt                     # eha.electrical_damping
        lk = load * k_current
        law = None if plain else self._force_law(c_e, rt, load)
        end_stop, h, h2, h6 = self._end_stop, self._h, self._h2, self._h6
        period = self.control_period_s
        zdot, dt, last = self._zdot_mv, self._road_dt, self._road_last
        d, v2, e, v1 = self._x
        t0 = self._k * period
        e_reg = 0.0
        # one statement per stage value below: a 4-tuple assignment would build a tuple
        for j in range(self.substeps):
            k = int((t0 + j * h) / dt + 1e-9)         # road.index (t >= 0: int() is floor)
            zd = zdot[k if k < last else last]
            # k1 at x
            v = v2 - v1
            if plain:
                f = v * (nc2 * abs(v) - c_e)
                i = lk * v / rt
            else:
                f, i = law(v)
            g = f - ks * d - cs * v + end_stop(d)
            k1a = v
            k1b = sg * g - se * e
            k1c = v1 - zd
            k1d = ug * g - ue * e
            p1 = i * i * r0
            # k2 at x + h/2 k1
            d_ = d + h2 * k1a
            v2_ = v2 + h2 * k1b
            e_ = e + h2 * k1c
            v1_ = v1 + h2 * k1d
            v = v2_ - v1_
            if plain:
                f = v * (nc2 * abs(v) - c_e)
                i = lk * v / rt
            else:
                f, i = law(v)
            g = f - ks * d_ - cs * v + end_stop(d_)
            k2a = v
            k2b = sg * g - se * e_
            k2c = v1_ - zd
            k2d = ug * g - ue * e_
            p2 = i * i * r0
            # k3 at x + h/2 k2
            d_ = d + h2 * k2a
            v2_ = v2 + h2 * k2b
            e_ = e + h2 * k2c
            v1_ = v1 + h2 * k2d
            v = v2_ - v1_
            if plain:
                f = v * (nc2 * abs(v) - c_e)
                i = lk * v / rt
            else:
                f, i = law(v)
            g = f - ks * d_ - cs * v + end_stop(d_)
            k3a = v
            k3b = sg * g - se * e_
            k3c = v1_ - zd
            k3d = ug * g - ue * e_
            p3 = i * i * r0
            # k4 at x + h k3, and the RK4 sums in rk4_step's order
            d_ = d + h * k3a
            v2_ = v2 + h * k3b
            e_ = e + h * k3c
            v1_ = v1 + h * k3d
            v = v2_ - v1_
            if plain:
                f = v * (nc2 * abs(v) - c_e)
                i = lk * v / rt
            else:
                f, i = law(v)
            g = f - ks * d_ - cs * v + end_stop(d_)
            d = d + h6 * (k1a + 2.0 * k2a + 2.0 * k3a + v)
            v2 = v2 + h6 * (k1b + 2.0 * k2b + 2.0 * k3b + (sg * g - se * e_))
            e = e + h6 * (k1c + 2.0 * k2c + 2.0 * k3c + (v1_ - zd))
            v1 = v1 + h6 * (k1d + 2.0 * k2d + 2.0 * k3d + (ug * g - ue * e_))
            e_reg += (p1 + 2.0 * p2 + 2.0 * p3 + i * i * r0) / 6.0 * h
        if not max(abs(d), abs(v2), abs(e), abs(v1)) < DIVERGENCE_BOUND:   # also catches NaN
            raise self._diverged(t0)
        self._x = (d, v2, e, v1)
        self._k += 1
        t1 = self._k * period
        vc, soc, vc_term, vb_term, i_cap, i_batt = self._store.step(self._vc, self._soc, e_reg / period,
                                                                    1.0 if ga else 0.0, 1.0 if gb else 0.0)
        self._vc = vc
        self._soc = soc
        v = v2 - v1
        if plain:
            f = v * (nc2 * abs(v) - c_e)
            i = lk * v / rt
        else:
            f, i = law(v)
        g = f - ks * d - cs * v + end_stop(d)
        a2 = sg * g - se * e
        a1 = ug * g - ue * e
        k = int(t1 / dt + 1e-9)
        # PlantOutputs' field order (OUTPUT_FIELDS), the general path's expressions
        self.output_values = (
            t1, a2, a1, d, v, v2, v1, e, kt * e, self._z_mv[k if k < last else last],
            f - m_j * (a2 - a1), abs(i), abs(k_emf * v), i * i * r0,
            vc_term, vb_term, soc, r, ga, gb, load > 0, i_cap, i_batt)

    # --- the stateful effects (module docstring) -------------------------------------------

    def _piston_velocity(self, d: float, v: float) -> float:
        """Velocity of the damping path: the column's piston, or what the play passes."""
        if self._k_oil:
            return self._u
        if self._gap:
            return fx.backlash_velocity(v, d, self._engaged, self._gap)
        return v

    def _rod_force_with_effects(self, d: float, v: float, c_e: float) -> float:
        """Rod force on the sprung mass: the damping path through the play / the oil column,
        plus the seal effects on the rod."""
        if self._k_oil:
            hyd = -self._col_force
        else:
            hyd = hydraulic_force(fx.backlash_velocity(v, d, self._engaged, self._gap), c_e, self.co)
        return hyd + seal_force(v, self.co)

    def _substeps_with_effects(self, d, v2, e, v1, t0, r, load):
        """The period's substeps with backlash and/or the oil column: RK4 of the quarter car
        (quarter_car.accelerations_v) with the rod force of _rod_force_with_effects (play
        state and column force held over the substep), then the play (effects.backlash_update)
        and the column (effects.oil_column_step) advance. Returns the state and the regen
        energy (trapezoidal in the piston velocity with the column, RK4-weighted without)."""
        co, h = self.co, self._h
        c_e = electrical_damping(r, load, co)
        gap, k_oil = self._gap, self._k_oil
        damper = fx.DamperLaw(0.0, c_e, co.c2, co.dead_band_m_s) if k_oil else None
        e_reg = 0.0
        for j in range(self.substeps):
            zd = self._zdot(t0 + j * h)

            def f(d_, v2_, e_, v1_):
                v = v2_ - v1_
                a2, a1 = accelerations_v(d_, v, e_, self._rod_force_with_effects(d_, v, c_e), co)
                return v, a2, v1_ - zd, a1  # noqa: B023 (called within this iteration only)

            def power(d_, v2_, v1_):
                if k_oil:
                    return 0.0
                i = generator_current(fx.backlash_velocity(v2_ - v1_, d_, self._engaged, gap) if gap
                                      else v2_ - v1_, r, load, co)
                return i * i * co.r0

            v_in0 = fx.backlash_velocity(v2 - v1, d, self._engaged, gap) if gap else v2 - v1
            h2 = 0.5 * h
            k1 = f(d, v2, e, v1)
            x2 = (d + h2 * k1[0], v2 + h2 * k1[1], e + h2 * k1[2], v1 + h2 * k1[3])
            k2 = f(*x2)
            x3 = (d + h2 * k2[0], v2 + h2 * k2[1], e + h2 * k2[2], v1 + h2 * k2[3])
            k3 = f(*x3)
            x4 = (d + h * k3[0], v2 + h * k3[1], e + h * k3[2], v1 + h * k3[3])
            k4 = f(*x4)
            if not k_oil:
                e_reg += h / 6.0 * (power(d, v2, v1) + 2.0 * power(x2[0], x2[1], x2[3])
                                    + 2.0 * power(x3[0], x3[1], x3[3]) + power(x4[0], x4[1], x4[3]))
            h6 = h / 6.0
            d += h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            v2 += h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            e += h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
            v1 += h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
            if gap:
                self._engaged = fx.backlash_update(d, self._engaged, gap)
            if k_oil:
                v_in1 = fx.backlash_velocity(v2 - v1, d, self._engaged, gap) if gap else v2 - v1
                i0 = generator_current(self._u, r, load, co)
                self._col_force, self._u = fx.oil_column_step(self._col_force, self._u, v_in0, v_in1, h, k_oil,
                                                              damper)
                i1 = generator_current(self._u, r, load, co)
                e_reg += 0.5 * h * (i0 * i0 + i1 * i1) * co.r0
        return d, v2, e, v1, e_reg


