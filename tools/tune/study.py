"""The tuning study (docs/tuning.md): the passive curve beside the front of the firmware's
passivity-clipped LQG over its design inputs, on paired roads.

What is run, all on ISO 8608 class C roads of `duration_s` each, one road per (speed, seed)
shared by every candidate (paired), the plant with the bypass discharge topology
(docs/physics.md#item-10: the generator keeps its load while the bank discharges, so a run
compares dampers, not the energy manager's cycle) and the bank starting at the set's 4 V:

* the passive curve: the batch simulator (plant_sim.batch, ideal fixed R) at every
  `curve_step`-th digipot code over the whole range, every speed and seed;
* the firmware in this process (firmware_py.controller through tools.firmware.fwsim.PlantHal, the
  sensor model's noise seeded with the road) holding the set's passive code (POLICY_PASSIVE):
  "passive", the reference of every change; and holding the code the curve finds best for
  Wk comfort at that speed: "best passive";
* the firmware's POLICY_LQG with the regulator of each design point: dlqr of the eq (25) cost on
  the model with the reflected rotor inertia (tools.firmware.design.regulator_gain), the Kalman filter of
  the generated constants unchanged (it does not depend on the regulator's weights). The grid is
  the product of factors on the paper's weights (q_acc, q_deflection, q_tyre, r_force), all at
  `front_speed_m_s`; at the other speeds the designs of that speed's front (at most
  `other_speed_designs` of them, the three chosen modes first).

Every change is paired: per seed the candidate's figure over the reference's on the same road,
then the mean and the spread over the seeds. Figures: Wk sigma_a (ISO 2631-1, plant_sim.comfort),
sigma_Fd, harvested energy (the integral of P_reg, the paper's regenerated energy).

The modes are picked at the front speed by the goals of docs/tuning.md#goals; where no design
meets a goal, the mode is the design nearest to it (the largest shortfall over its conditions
smallest) and the result says by how much it misses.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
import types
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from eha_common.errors import InputError

ROAD_CLASS = "C"
FIGURES = ("sigma_a_wk", "sigma_a", "sigma_fd", "harvested_energy_j", "sigma_a_0_3hz", "sigma_a_3_7hz",
           "sigma_a_7_15hz", "sigma_a_15_50hz")
# the three figures the goals and the front are about: minimise, minimise, maximise
OBJECTIVES = (("sigma_a_wk", -1), ("sigma_fd", -1), ("harvested_energy_j", +1))
MODES = ("comfort", "balanced", "harvest")
WEIGHT_KEYS = ("q_acc", "q_deflection", "q_tyre", "r_force")


class TuneInputError(InputError):
    """A bad study request (speeds, seeds, duration, grid factors)."""


@dataclass(frozen=True)
class StudySpec:
    params: str = "paper_table1"
    speeds_m_s: tuple[float, ...] = (10.0, 20.0, 30.0)
    front_speed_m_s: float = 20.0
    seeds: tuple[int, ...] = (0, 1, 2)
    duration_s: float = 60.0
    curve_step: int = 4
    q_acc_factors: tuple[float, ...] = (1.0,)
    q_deflection_factors: tuple[float, ...] = (1.0, 3.0)
    q_tyre_factors: tuple[float, ...] = (1.0, 3.0, 10.0, 30.0)
    r_force_factors: tuple[float, ...] = (0.1,)
    other_speed_designs: int = 4
    # the tyre term of eq (23): None = firmware_py/firmware.toml's [gain_table].tyre_weight_on
    tyre_weight_on: str | None = None

    def check(self) -> None:
        if not self.speeds_m_s or any(not (math.isfinite(u) and 2.5 <= u <= 40.0) for u in self.speeds_m_s):
            raise TuneInputError(f"speeds {self.speeds_m_s}: expected one or more speeds in 2.5..40 m/s "
                                 f"(the gain table's range)")
        if self.front_speed_m_s not in self.speeds_m_s:
            raise TuneInputError(f"front speed {self.front_speed_m_s:g} m/s: expected one of the speeds "
                                 f"{', '.join(f'{u:g}' for u in self.speeds_m_s)}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise TuneInputError(f"seeds {self.seeds}: expected one or more distinct road seeds")
        if not (math.isfinite(self.duration_s) and 1.0 <= self.duration_s <= 600.0):
            raise TuneInputError(f"duration {self.duration_s}: expected 1..600 s per road")
        if not 1 <= self.curve_step <= 64:
            raise TuneInputError(f"curve step {self.curve_step}: expected 1..64 digipot codes")
        for name in ("q_acc_factors", "q_deflection_factors", "q_tyre_factors", "r_force_factors"):
            v = getattr(self, name)
            if not v or any(not (math.isfinite(x) and x > 0) for x in v):
                raise TuneInputError(f"{name.replace('_', '-')} {v}: expected one or more factors > 0")


def design_grid(spec: StudySpec) -> list[dict[str, float]]:
    """The design points: the paper's weights (tools.firmware.design.LqrWeights) times each factor."""
    from tools.firmware.design import LqrWeights

    base = LqrWeights()
    out = []
    for fa, fd, ft, fr in itertools.product(spec.q_acc_factors, spec.q_deflection_factors, spec.q_tyre_factors,
                                            spec.r_force_factors):
        out.append({"q_acc": base.q_acc * fa, "q_deflection": base.q_deflection * fd,
                    "q_tyre": base.q_tyre * ft, "r_force": base.r_force * fr})
    return out


def study_params(name: str):
    """The study's plant: the named set with the bypass discharge topology (module docstring)."""
    from plant_sim.params import load_params

    p = load_params(name)
    if p.storage.discharge_topology != "bypass":
        p = p.with_values(storage={"discharge_topology": "bypass"})
    return p


def constants_with_gains(weights: dict[str, float] | None, tyre_weight_on: str, params_name: str,
                         passive_code: int | None = None):
    """The generated constants with the regulator row GT_K of every bin designed for `weights`
    (None: as generated) and, when given, another passive code: a module-like namespace that
    firmware_py.controller.Controller takes as `constants`."""
    from firmware_py import constants as generated

    ns = types.SimpleNamespace(**{k: getattr(generated, k) for k in dir(generated) if k.isupper()})
    if weights is not None:
        from tools.firmware.design import LqrWeights, regulator_gain
        from tools.firmware.gains import load_design

        design = load_design()
        w = LqrWeights(tyre_weight_on=tyre_weight_on, **weights)
        params = study_params(params_name)
        k = []
        for u in generated.GT_SPEEDS_M_S:
            ku, _ = regulator_gain(params, u, generated.CONTROL_PERIOD_S, w, design.road_class, True)
            k.extend(float(x) for x in ku)
        ns.GT_K = tuple(k)
        # every drive mode runs the design (the study compares designs, not mode switches)
        ns.GT_MODE_K = tuple(k) * int(generated.MODE_COUNT)
    if passive_code is not None:
        ns.DIGIPOT_PASSIVE_CODE = int(passive_code)
    return ns


def firmware_run(job: dict[str, Any]) -> dict[str, Any]:
    """One closed-loop run of the firmware in this process (a worker's call; plain data in and
    out). job: params, speed_m_s, seed, duration_s, policy ("lqg" | "passive"), weights (lqg),
    tyre_weight_on, passive_code (passive; None = the set's)."""
    from firmware_py.controller import POLICY_LQG, POLICY_PASSIVE, Controller
    from plant_sim.eha import PlantCoefficients
    from plant_sim.metrics import metrics_from_series
    from plant_sim.plant import ScalarPlant
    from plant_sim.road import iso8608_road
    from plant_sim.sensors import SensorModel
    from tools.firmware.fwsim import PlantHal

    t0 = time.perf_counter()
    params = study_params(job["params"])
    ticks = int(round(job["duration_s"] * 1000))
    road = iso8608_road(ROAD_CLASS, job["speed_m_s"], job["duration_s"] + 1.0, 1e-3, job["seed"])
    plant = ScalarPlant(params, road, control_period_s=1e-3, substeps=10)
    hal = PlantHal(plant, SensorModel(seed=job["seed"]), job["speed_m_s"])
    if job["policy"] == "lqg":
        ctl = Controller(POLICY_LQG, constants=constants_with_gains(job["weights"], job["tyre_weight_on"],
                                                                    job["params"]))
    else:
        ctl = Controller(POLICY_PASSIVE, constants=constants_with_gains(None, "", job["params"],
                                                                        job.get("passive_code")))
    a, fd, pr, v = (np.empty(ticks) for _ in range(4))
    faults = 0
    for i in range(ticks):
        ctl.tick(hal)
        faults += ctl.fault != 0
        o = hal.advance()
        a[i], fd[i], pr[i], v[i] = o.sprung_acc_m_s2, o.tyre_dynamic_force_n, o.regen_power_w, o.suspension_velocity_m_s
    m = metrics_from_series(PlantCoefficients.from_params(params), a, fd, pr, v).as_dict()
    out = {k: m[k] for k in FIGURES}
    out["fault_ticks"] = int(faults)
    out["wall_s"] = time.perf_counter() - t0
    return out


def passive_curve_run(job: dict[str, Any]) -> dict[str, Any]:
    """The batch simulator at the codes of job["codes"] on one road (a worker's call)."""
    from plant_sim.batch import simulate_batch
    from plant_sim.road import iso8608_road

    t0 = time.perf_counter()
    params = study_params(job["params"])
    gen = params.generator
    r = np.array([gen.digipot_resistance_ohm(c) for c in job["codes"]])
    road = iso8608_road(ROAD_CLASS, job["speed_m_s"], job["duration_s"] + 1.0, 1e-3, job["seed"])
    # the firmware runs' road (one second longer than the run: the plant's margin), cut to the
    # run's length so that the batch simulates the same periods on the same road
    n = int(round(job["duration_s"] * 1000))
    road = dataclasses.replace(road, t_s=road.t_s[:n + 1], z_m=road.z_m[:n + 1], zdot_m_s=road.zdot_m_s[:n + 1])
    res = simulate_batch([params] * len(r), road, policy="passive", resistance_ohm=r)
    out = {k: [float(x) for x in np.asarray(getattr(res, k))] for k in FIGURES}
    out["wall_s"] = time.perf_counter() - t0
    return out


def _paired(cand: dict[int, dict], ref: dict[int, dict], seeds) -> dict[str, dict[str, float]]:
    """Per figure: the change in percent per seed (candidate / reference - 1), its mean, min, max."""
    out = {}
    for k in ("sigma_a_wk", "sigma_fd", "harvested_energy_j", "sigma_a"):
        per = [100.0 * (cand[s][k] / ref[s][k] - 1.0) for s in seeds]
        out[k] = {"mean": float(np.mean(per)), "min": float(np.min(per)), "max": float(np.max(per)),
                  "per_seed": [float(x) for x in per]}
    return out


def _mean(runs: dict[int, dict], seeds) -> dict[str, float]:
    return {k: float(np.mean([runs[s][k] for s in seeds])) for k in FIGURES}


def pareto_front(points: list[dict[str, float]]) -> list[int]:
    """Indices of the points no other point beats on every objective (OBJECTIVES) at once."""
    def key(p):
        return np.array([sign * p[k] for k, sign in OBJECTIVES])   # larger is better
    vals = [key(p) for p in points]
    front = []
    for i, vi in enumerate(vals):
        if not any(np.all(vj >= vi) and np.any(vj > vi) for j, vj in enumerate(vals) if j != i):
            front.append(i)
    return front


# The goals (docs/tuning.md#goals), as conditions on the paired mean changes in percent: each
# condition is (against, figure, bound, direction): change <= bound ("max") or >= bound ("min").
GOALS = {
    "comfort": ("Wk sigma_a at least 15 % below the best passive setting for comfort, sigma_Fd at most 5 % "
                "above that setting's",
                (("best_passive", "sigma_a_wk", -15.0, "max"), ("best_passive", "sigma_fd", 5.0, "max"))),
    "balanced": ("better than passive on all three at once: Wk sigma_a at least 10 % lower, sigma_Fd and "
                 "harvested energy no worse",
                 (("passive", "sigma_a_wk", -10.0, "max"), ("passive", "sigma_fd", 0.0, "max"),
                  ("passive", "harvested_energy_j", 0.0, "min"))),
    "harvest": ("at least 1.5x the passive harvested energy with Wk sigma_a and sigma_Fd no worse",
                (("passive", "harvested_energy_j", 50.0, "min"), ("passive", "sigma_a_wk", 0.0, "max"),
                 ("passive", "sigma_fd", 0.0, "max"))),
}
# what a mode prefers among the designs that meet its goal
PREFER = {"comfort": ("best_passive", "sigma_a_wk", -1), "balanced": ("passive", "sigma_a_wk", -1),
          "harvest": ("passive", "harvested_energy_j", +1)}


def shortfalls(mode: str, changes: dict[str, dict]) -> list[float]:
    """Per goal condition, how far the paired mean change misses it (percentage points, 0 = met)."""
    out = []
    for against, fig, bound, how in GOALS[mode][1]:
        c = changes[against][fig]["mean"]
        out.append(max(0.0, c - bound) if how == "max" else max(0.0, bound - c))
    return out


def pick_mode(mode: str, designs: list[dict], speed_key: str) -> int:
    """The design of `mode`: the preferred one among those meeting the goal, else the nearest."""
    met = [i for i, d in enumerate(designs) if speed_key in d["speeds"]
           and max(shortfalls(mode, d["speeds"][speed_key]["change"])) == 0.0]
    against, fig, sign = PREFER[mode]
    if met:
        return max(met, key=lambda i: sign * designs[i]["speeds"][speed_key]["change"][against][fig]["mean"])
    cands = [i for i, d in enumerate(designs) if speed_key in d["speeds"]]
    return min(cands, key=lambda i: (max(shortfalls(mode, designs[i]["speeds"][speed_key]["change"])),
                                     sum(shortfalls(mode, designs[i]["speeds"][speed_key]["change"]))))


def speed_key(u: float) -> str:
    return f"{u:g}"


@dataclass
class StudyResult:
    data: dict[str, Any] = field(default_factory=dict)


def run_study(spec: StudySpec, map_calls: Callable[..., list],
              progress: Callable[[str], None] = lambda m: None) -> dict[str, Any]:
    """The whole study (module docstring); map_calls(fn, items, progress) runs the calls (an
    executor's, tools.executor.Executor.map_calls)."""
    from firmware_py import constants as generated
    from plant_sim.params import load_params

    spec.check()
    if spec.tyre_weight_on is None:
        from tools.firmware.gains import load_design

        spec = dataclasses.replace(spec, tyre_weight_on=load_design().tyre_weight_on)
    t0 = time.perf_counter()
    params = study_params(spec.params)
    if load_params(spec.params).hash != generated.PARAM_HASH and spec.params == generated.PARAM_SET_SOURCE:
        raise TuneInputError(f"firmware_py/constants.py was generated for another {spec.params}: run eha gains")
    gen = params.generator
    codes = sorted(set(range(0, gen.digipot_taps, spec.curve_step)) | {gen.digipot_taps - 1})
    base = {"params": spec.params, "duration_s": spec.duration_s, "tyre_weight_on": spec.tyre_weight_on}
    seeds = list(spec.seeds)

    # 1. the passive curve (batch simulator), every speed and seed
    curve_jobs = [{**base, "speed_m_s": u, "seed": s, "codes": codes} for u in spec.speeds_m_s for s in seeds]
    progress(f"passive curve: {len(curve_jobs)} batch runs of {len(codes)} codes")
    curve_out = map_calls(passive_curve_run, curve_jobs, progress)
    curve: dict[str, Any] = {}
    best_code: dict[str, int] = {}
    for u in spec.speeds_m_s:
        runs = [r for j, r in zip(curve_jobs, curve_out) if j["speed_m_s"] == u]
        mean = {k: [float(np.mean([r[k][i] for r in runs])) for i in range(len(codes))] for k in FIGURES}
        i_best = int(np.argmin(mean["sigma_a_wk"]))
        best_code[speed_key(u)] = codes[i_best]
        curve[speed_key(u)] = {"codes": codes, "resistance_ohm": [gen.digipot_resistance_ohm(c) for c in codes],
                               "mean": mean, "best_comfort_code": codes[i_best]}

    # 2. the firmware holding the passive code and the best passive code, every speed and seed;
    #    the regulator's grid at the front speed
    grid = design_grid(spec)
    jobs: list[dict] = []
    for u in spec.speeds_m_s:
        for s in seeds:
            jobs.append({**base, "speed_m_s": u, "seed": s, "policy": "passive", "passive_code": None,
                         "role": "passive"})
            jobs.append({**base, "speed_m_s": u, "seed": s, "policy": "passive",
                         "passive_code": best_code[speed_key(u)], "role": "best_passive"})
    for i, w in enumerate(grid):
        for s in seeds:
            jobs.append({**base, "speed_m_s": spec.front_speed_m_s, "seed": s, "policy": "lqg", "weights": w,
                         "role": "design", "design": i})
    progress(f"firmware: {len(jobs)} closed-loop runs of {spec.duration_s:g} s")
    outs = map_calls(firmware_run, jobs, progress)

    refs: dict[str, dict[str, dict[int, dict]]] = {}
    designs = [{"id": i, "inputs": {**w, "tyre_weight_on": spec.tyre_weight_on, "lqr_with_inertia": True},
                "speeds": {}} for i, w in enumerate(grid)]
    design_runs: dict[tuple[int, str], dict[int, dict]] = {}

    def collect(js, os_):
        for j, o in zip(js, os_):
            key = speed_key(j["speed_m_s"])
            if j["role"] == "design":
                design_runs.setdefault((j["design"], key), {})[j["seed"]] = o
            else:
                refs.setdefault(key, {}).setdefault(j["role"], {})[j["seed"]] = o

    def summarise(i: int, key: str) -> None:
        runs = design_runs[(i, key)]
        designs[i]["speeds"][key] = {
            "mean": _mean(runs, seeds), "fault_ticks": int(sum(r["fault_ticks"] for r in runs.values())),
            "change": {"passive": _paired(runs, refs[key]["passive"], seeds),
                       "best_passive": _paired(runs, refs[key]["best_passive"], seeds)}}

    collect(jobs, outs)
    fkey = speed_key(spec.front_speed_m_s)
    for i in range(len(grid)):
        summarise(i, fkey)
    modes = {m: pick_mode(m, designs, fkey) for m in MODES}

    # 3. the other speeds: the chosen modes, then the rest of the front speed's front
    front_ids = [d["id"] for d in (designs[i] for i in pareto_front([d["speeds"][fkey]["mean"] for d in designs]))]
    chosen = list(dict.fromkeys([modes[m] for m in MODES] + front_ids))[:max(spec.other_speed_designs, 3)]
    other = [u for u in spec.speeds_m_s if u != spec.front_speed_m_s]
    jobs2 = [{**base, "speed_m_s": u, "seed": s, "policy": "lqg", "weights": grid[i], "role": "design", "design": i}
             for u in other for i in chosen for s in seeds]
    if jobs2:
        progress(f"firmware: {len(jobs2)} closed-loop runs at {', '.join(f'{u:g}' for u in other)} m/s")
        collect(jobs2, map_calls(firmware_run, jobs2, progress))
        for u in other:
            for i in chosen:
                summarise(i, speed_key(u))

    fronts = {}
    for u in spec.speeds_m_s:
        key = speed_key(u)
        ids = [d["id"] for d in designs if key in d["speeds"]]
        fronts[key] = [ids[k] for k in pareto_front([designs[i]["speeds"][key]["mean"] for i in ids])]

    mode_out = {}
    for m in MODES:
        d = designs[modes[m]]
        ch = d["speeds"][fkey]["change"]
        miss = shortfalls(m, ch)
        mode_out[m] = {"design": d["id"], "inputs": d["inputs"], "goal": GOALS[m][0],
                       "goal_met": max(miss) == 0.0,
                       "shortfall_pp": {f"{a}.{f}": s for (a, f, _, _), s in zip(GOALS[m][1], miss)},
                       "change_pct": {key: d["speeds"][key]["change"] for key in d["speeds"]}}
    references = {key: {role: {"mean": _mean(runs, seeds), "per_seed": {str(s): runs[s] for s in seeds},
                               "code": (best_code[key] if role == "best_passive"
                                        else generated.DIGIPOT_PASSIVE_CODE)}
                        for role, runs in refs[key].items()} for key in refs}
    for i, d in enumerate(designs):
        for key in d["speeds"]:
            d["speeds"][key]["per_seed"] = {str(s): design_runs[(i, key)][s] for s in seeds}
    return {
        "schema": "eha-tune", "version": 1,
        "config": {**asdict(spec), "road_class": ROAD_CLASS, "discharge_topology": "bypass",
                   "supercap_initial_v": params.storage.supercap_initial_v, "params_hash": params.hash,
                   "passive_code": generated.DIGIPOT_PASSIVE_CODE,
                   "passive_resistance_ohm": gen.digipot_resistance_ohm(generated.DIGIPOT_PASSIVE_CODE)},
        "passive_curve": curve, "references": references, "designs": designs, "fronts": fronts,
        "modes": mode_out, "wall_time_s": time.perf_counter() - t0,
    }
