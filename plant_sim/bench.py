"""The bench-test mode of the plant: a displacement-controlled force-characteristic test as
on the paper's ES-6-230 vibration table (section 3.2). The table imposes the rod displacement
x(t) as sine segments; the rig's DAQ samples the displacement, the load-cell force and the
generator loop current. No quarter car is involved: the EHA unit (spring ks in parallel with
the hydraulic damping path) is driven directly.

Physics, per sample, from the same pieces as the rest of plant_sim:
* the EHA law of plant_sim.eha (its PlantCoefficients: ks, cs, electrical damping c_e(R) at
  the load R, pipeline C2 with the sign of v, the reflected rotor mass m_J of the
  consistent form; the rig is physical, so the pipeline term always keeps the sign of v);
* the extra effects of plant_sim.effects with the sizes of `params.effects`, stepped on
  scalars exactly as the effects module documents: the backlash play operator, the oil column
  as a state (RK4 substeps of oil_column_force_rate), seal friction, offset, the rectifier
  dead band (through DamperLaw and rectified_current), and the force channel's DelayLine;
* the end stops of `params.end_stops` (plant_sim.quarter_car.end_stop_force): a displacement
  past the bump or rebound travel compresses a stop, whose force the load cell sees too;
* the force-test effects of `bench` (plant_sim.effects.BenchEffects): the bypass leak between
  the piston and the motor (bypass_velocity; behind an oil column the column's inverse law is
  bypass_piston_velocity), the progressive gas spring, and the inherent damping drifting with
  the energy dissipated so far (a state, summed per sample).

Sign: `force_n` is the load-cell force, positive when it resists a positive displacement or
velocity (F = ks x + c v + C2 v|v| + ...), the convention of the force-test file; the quarter
car's `actuator_force_n` is the opposite sign convention (force on the sprung mass).

The motion: each segment is `cycles` whole periods of amplitude sin(2 pi f t), faded in and
out over half a period with a raised cosine so that x, v and a are continuous from segment
to segment (a real table ramps the same way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from eha_common.errors import ParameterError
from plant_sim import effects as fx
from plant_sim.eha import PlantCoefficients, electrical_damping
from plant_sim.params import EffectsParams, ParamSet
from plant_sim.quarter_car import end_stop_force


@dataclass(frozen=True)
class SineSegment:
    frequency_hz: float
    amplitude_m: float
    cycles: int

    @property
    def duration_s(self) -> float:
        return self.cycles / self.frequency_hz


#: the paper's identification test (section 3.2) and a 0.5-3 Hz sweep of 16 s
PAPER_IDENTIFICATION_TEST = (SineSegment(1.0, 0.030, 12),)
SWEEP_16S = (SineSegment(0.5, 0.030, 3), SineSegment(1.0, 0.030, 4), SineSegment(2.0, 0.025, 6),
             SineSegment(3.0, 0.020, 9))


@dataclass(frozen=True)
class TableLimits:
    """What the bench-mode plant's table and DAQ can do (docs/wire.md#the-plant-process states
    them; the discrepancy workflow designs its next experiment inside them):
    * stroke: +-40 mm amplitude, inside the DAQ displacement range of +-40.96 mm (EHA_DAQ
      DaqDisplacement, 10 um steps), where a larger motion would be sent saturated;
    * velocity: 1.0 m/s peak, where the nominal damping force at Table 1 with the digipot at
      its lowest resistance (~1.75 kN) stays inside the force range with room for the spring;
    * force: 3.0 kN peak predicted, 8 % inside the DAQ force range of +-3276.7 N (DaqForce);
    * frequency: 0.05..25 Hz, at least 40 DAQ samples (1 ms) per period;
    * length: at most 60 s of one segment (the DaqStep counter and the log stay small)."""
    stroke_m: float = 0.040
    velocity_m_s: float = 1.0
    force_n: float = 3000.0
    frequency_min_hz: float = 0.05
    frequency_max_hz: float = 25.0
    duration_max_s: float = 60.0
    sample_period_s: float = 1e-3


TABLE_LIMITS = TableLimits()
NO_BENCH_EFFECTS = fx.BenchEffects()


def motion_record(segments: Sequence[SineSegment], time_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """imposed_motion over an array of times (x, v, a arrays)."""
    rows = np.array([imposed_motion(segments, float(t)) for t in time_s])
    return rows[:, 0], rows[:, 1], rows[:, 2]


def check_segments(segments: Sequence[SineSegment]) -> None:
    if not segments:
        raise ParameterError("bench test: no sine segments given")
    for i, s in enumerate(segments):
        if not (0.05 <= s.frequency_hz <= 50.0):
            raise ParameterError(f"bench test: segment {i} frequency_hz = {s.frequency_hz}: expected 0.05..50 Hz")
        if not (0.0 < s.amplitude_m <= 0.1):
            raise ParameterError(f"bench test: segment {i} amplitude_m = {s.amplitude_m}: expected 0 < A <= 0.1 m")
        if int(s.cycles) != s.cycles or s.cycles < 1:
            raise ParameterError(f"bench test: segment {i} cycles = {s.cycles}: expected a whole number >= 1")


#: the effects a bench test can switch on: the plant's (EffectsParams) and the force test's own
EFFECT_NAMES = (*EffectsParams.__dataclass_fields__, *fx.BenchEffects.__dataclass_fields__)


def split_effects(params: ParamSet, effects: dict[str, float]) -> tuple[ParamSet, fx.BenchEffects]:
    """Effect sizes by name -> (the parameter set with the plant's effects, the force test's
    BenchEffects); a size out of its range is a ParameterError naming it."""
    bench_names = set(fx.BenchEffects.__dataclass_fields__)
    try:
        bench = fx.BenchEffects(**{k: v for k, v in effects.items() if k in bench_names})
    except ValueError as exc:
        raise ParameterError(str(exc)) from None
    plant = {k: v for k, v in effects.items() if k not in bench_names}
    return (params.with_values(effects=plant) if plant else params), bench


def imposed_motion(segments: Sequence[SineSegment], t: float) -> tuple[float, float, float]:
    """x, v, a of the table at time t (zero before the start and after the end)."""
    t0 = 0.0
    for s in segments:
        dur = s.duration_s
        if t0 <= t < t0 + dur:
            tau = t - t0
            w = 2.0 * math.pi * s.frequency_hz
            fade = 0.5 / s.frequency_hz
            env, d_env, dd_env = 1.0, 0.0, 0.0
            for z, sign in ((tau, 1.0), (dur - tau, -1.0)):
                if z < fade:
                    ph = math.pi * z / fade
                    env = 0.5 * (1.0 - math.cos(ph))
                    d_env = sign * 0.5 * math.pi / fade * math.sin(ph)
                    dd_env = 0.5 * (math.pi / fade) ** 2 * math.cos(ph)
            sn, cs = math.sin(w * tau), math.cos(w * tau)
            a = s.amplitude_m
            return (a * env * sn, a * (d_env * sn + env * w * cs),
                    a * (dd_env * sn + 2.0 * d_env * w * cs - env * w * w * sn))
        t0 += dur
    return 0.0, 0.0, 0.0


@dataclass(frozen=True)
class BenchSample:
    time_s: float
    displacement_m: float
    velocity_m_s: float
    acceleration_m_s2: float
    force_n: float          # load cell, after the sensor delay
    current_a: float        # generator loop current
    emf_v: float


class BenchPlant:
    """One force-characteristic test, stepped one DAQ sample at a time (the plant server's
    bench-test mode calls step() once per frame) or run whole (run())."""

    def __init__(self, params: ParamSet, segments: Sequence[SineSegment] = SWEEP_16S, *,
                 sample_period_s: float = 1e-3, load_resistance_ohm: float | None = None,
                 substeps: int = 10, bench: fx.BenchEffects = NO_BENCH_EFFECTS) -> None:
        check_segments(segments)
        if not (0.0 < sample_period_s <= 0.01):
            raise ParameterError(f"bench test: sample_period_s = {sample_period_s}: expected 0 < dt <= 0.01 s")
        if substeps < 1:
            raise ParameterError(f"bench test: substeps = {substeps}: expected >= 1")
        self.params = params
        self.segments = tuple(segments)
        self.dt = sample_period_s
        self.substeps = int(substeps)
        gen = params.generator
        co = PlantCoefficients.from_params(params)
        self._co = co
        eff = params.effects
        self.effects = eff
        self.bench = bench
        self.energy_j = 0.0
        self.spring = float(co.ks)
        self.reflected_mass_kg = float(co.reflected_mass)
        self.set_load_resistance(gen.passive_resistance_ohm if load_resistance_ohm is None else load_resistance_ohm)
        self.k_emf = fx.emf_per_velocity_v_s_per_m(params.eha, gen)
        self.duration_s = sum(s.duration_s for s in self.segments)
        self.n_samples = int(math.floor(self.duration_s / self.dt + 1e-9))
        self._k = 0
        x0, v0, _ = imposed_motion(self.segments, 0.0)
        self._engaged = x0
        self._u_prev = fx.backlash_velocity(v0, x0, self._engaged, eff.backlash_m)
        self._column = float(self.law.force(self._u_prev))
        self._delay = fx.DelayLine(eff.sensor_delay_s, self.dt) if eff.sensor_delay_s > 0 else None

    def set_load_resistance(self, load_resistance_ohm: float) -> None:
        """The generator's load from the next step on (the plant server's bench mode applies the
        digipot code of each EHA_CMD). The oil-column and backlash states carry over: a
        load change on the rig does not reset the hydraulics."""
        r_load = float(load_resistance_ohm)
        if not r_load >= 0:
            raise ParameterError(f"bench test: load_resistance_ohm = {r_load}: expected >= 0")
        gen = self.params.generator
        self.load_resistance_ohm = r_load
        self.base_law = fx.DamperLaw(float(self._co.cs), float(electrical_damping(r_load, 1.0, self._co)),
                                float(self._co.c2),
                                     fx.rectifier_dead_band_m_s(self.effects.rectifier_drop_v, self.params.eha, gen))
        self._drift_law()
        self.loop_resistance_ohm = gen.winding_resistance_ohm + r_load + gen.regen_circuit_resistance_ohm

    def _drift_law(self) -> None:
        """The damping law at the energy dissipated so far (the base law without a drift)."""
        b = self.base_law
        drift = self.bench.damping_drift_n_s_per_m_per_kj
        if drift == 0.0:
            self.law = b
            return
        cs = fx.drifted_inherent_damping(b.c_inherent_n_s_per_m, getattr(self, "energy_j", 0.0), drift)
        self.law = fx.DamperLaw(cs, b.c_electric_n_s_per_m, b.c_quad_n_s2_per_m2, b.dead_band_m_s)

    @property
    def done(self) -> bool:
        return self._k >= self.n_samples

    def _damping_path(self, t: float) -> tuple[float, float]:
        """(hydraulic force, motor-path velocity, piston velocity) at sample time t, advancing
        the states."""
        eff = self.effects
        x, v, _ = imposed_motion(self.segments, t)
        self._engaged = fx.backlash_update(x, self._engaged, eff.backlash_m) if eff.backlash_m else x
        u = fx.backlash_velocity(v, x, self._engaged, eff.backlash_m)
        k_oil = eff.oil_compressibility_n_per_m
        leak = self.bench.leakage_m_s_at_1kn
        if k_oil <= 0.0 or self._k == 0:
            self._u_prev = u
            if k_oil <= 0.0:
                w = float(fx.bypass_velocity(u, self.law, leak))
                return float(self.law.force(w)), w, u
            return self._column, float(self.law.velocity(self._column)), u
        # RK4 on the column force over the sample, rod-side velocity linear in between
        h = self.dt / self.substeps
        f = self._column
        u0, u1 = self._u_prev, u
        for j in range(self.substeps):
            ua = u0 + (u1 - u0) * j / self.substeps
            ub = u0 + (u1 - u0) * (j + 1) / self.substeps
            um = 0.5 * (ua + ub)
            if leak:  # the column drives a leaking path: its inverse law has the bypass in it
                def rate(ff: float, vv: float) -> float:
                    return k_oil * (vv - fx.bypass_piston_velocity(ff, self.law, leak))
                k1 = rate(f, ua)
                k2 = rate(f + 0.5 * h * k1, um)
                k3 = rate(f + 0.5 * h * k2, um)
                k4 = rate(f + h * k3, ub)
            else:
                k1 = fx.oil_column_force_rate(f, ua, k_oil, self.law)
                k2 = fx.oil_column_force_rate(f + 0.5 * h * k1, um, k_oil, self.law)
                k3 = fx.oil_column_force_rate(f + 0.5 * h * k2, um, k_oil, self.law)
                k4 = fx.oil_column_force_rate(f + h * k3, ub, k_oil, self.law)
            f += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
        self._column = f
        self._u_prev = u
        return f, float(self.law.velocity(f)), u

    def step(self) -> BenchSample:
        """The DAQ sample at t = k dt, then k += 1."""
        t = self._k * self.dt
        eff = self.effects
        x, v, a = imposed_motion(self.segments, t)
        hydraulic, w, u = self._damping_path(t)
        if self.bench.damping_drift_n_s_per_m_per_kj:
            # the oil warms by what the damping path absorbs over this sample
            self.energy_j += hydraulic * u * self.dt
            self._drift_law()
        force = (self.spring * x + fx.progressive_spring_force(x, self.bench.progressive_spring_n_per_m3) + hydraulic
                 + fx.coulomb_friction_force(v, eff.coulomb_friction_n)
                 + fx.inertia_force(a, self.reflected_mass_kg)
                 + fx.force_offset(x, eff.force_offset_n)
                 - end_stop_force(x, self._co))
        measured = self._delay.push(force) if self._delay is not None else force
        emf = self.k_emf * w
        current = fx.rectified_current(emf, eff.rectifier_drop_v, self.loop_resistance_ohm)
        self._k += 1
        return BenchSample(t, x, v, a, measured, current, emf)

    def run(self) -> dict[str, np.ndarray]:
        """Every remaining sample, as arrays keyed like the force-test file's columns."""
        rows = []
        while not self.done:
            rows.append(self.step())
        return {"time_s": np.array([r.time_s for r in rows]),
                "displacement_m": np.array([r.displacement_m for r in rows]),
                "force_N": np.array([r.force_n for r in rows]),
                "velocity_m_s": np.array([r.velocity_m_s for r in rows]),
                "current_A": np.array([r.current_a for r in rows])}
