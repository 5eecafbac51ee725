"""`eha optimize`: the paper's single-objective GA over the EHA's A, q and ke (section 5.2:
maximise sigma_Preg, eq (29), under eq (30): 0.2 <= xi <= 0.4 and sigma_Fd <= G/3), with
pymoo, seeded; and, beyond the paper, NSGA-II for the Pareto front of ride comfort (sigma_a)
against regeneration (sigma_Preg) under the same constraints.

Every generation is ONE batched evaluation of the whole population through the executor
(tools.executor: in-process, or over Dask workers); nothing here loops over individuals.

The objective is pooled over `segments` independent realisations of the C road (seeds
road_seed .. road_seed + K - 1), each duration / K long: the pooled RMS sqrt(mean sigma_i^2)
is exactly the RMS over all K records, so K = 2 x 5 s carries as many samples as the paper's
one 10 s run, and the K records run concurrently on K workers (a batch's cost barely depends
on its width, so this, not splitting the population, is what a second core buys). The
optimum is then simulated on the paper's single 10 s road and reported next to Table 1."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from pymoo.core.callback import Callback
from pymoo.core.problem import Problem

from eha_common.errors import InputError
from plant_sim.params import ParamSet
from tools.executor import Evaluation, Executor, RoadSpec

# Table 1 of the paper (the optimum it reports), in the parameter files' units.
PAPER_TABLE1 = {"piston_area_m2": 7.66e-4, "motor_displacement_ml_per_rev": 4.25, "ke_v_min_per_rev": 8.28e-3}
VARIABLES = ("piston_area_m2", "motor_displacement_ml_per_rev", "ke_v_min_per_rev")
# The paper prints no search box. This one spans roughly +-35 % around Table 1 and the
# suggested "before" set, inside what a compact EHA of this class can have.
DEFAULT_BOUNDS = {
    "piston_area_m2": (5.0e-4, 1.0e-3),
    "motor_displacement_ml_per_rev": (3.0, 6.0),
    "ke_v_min_per_rev": (5.0e-3, 1.2e-2),
}
XI_MIN, XI_MAX = 0.2, 0.4
DIVERGED_PENALTY = 1e9


def with_design(base: ParamSet, x: np.ndarray) -> ParamSet:
    """The base set with A, q, ke replaced by one design vector."""
    return base.with_values(eha={"piston_area_m2": float(x[0]), "motor_displacement_ml_per_rev": float(x[1])},
                            generator={"ke_v_min_per_rev": float(x[2])})


def segment_evaluations(duration_s: float, dt_s: float, road_seed: int, policy: str,
                        segments: int) -> list[Evaluation]:
    """K independent C-road realisations of duration / K each (module docstring)."""
    if segments < 1:
        raise InputError(f"--segments {segments}: expected an integer >= 1")
    return [Evaluation(road=RoadSpec(kind="iso8608", duration_s=duration_s / segments, dt_s=dt_s, road_class="C",
                                     speed_m_s=20.0, seed=road_seed + i), policy=policy, dt_s=dt_s)
            for i in range(segments)]


def pool_segments(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Metrics over K equally long records: RMS values pooled exactly; G/3 is shared; eta and
    xi (whose pipeline part is an energy-equivalent coefficient of each run) are ratios of
    sums the batch result does not expose, so they are the means of the segments' values."""
    if len(parts) == 1:
        return parts[0]
    out = {k: np.sqrt(np.mean([p[k] ** 2 for p in parts], axis=0)) for k in ("sigma_a", "sigma_fd", "sigma_preg")}
    out["xi"] = np.mean([p["xi"] for p in parts], axis=0)
    out["eta"] = np.mean([p["eta"] for p in parts], axis=0)
    g3 = parts[0]["g3_margin_n"] + parts[0]["sigma_fd"]
    out["g3_margin_n"] = g3 - out["sigma_fd"]
    return out


def constraint_matrix(metrics: dict[str, np.ndarray]) -> np.ndarray:
    """Eq (30) written as g <= 0 (pymoo's convention, as the paper's toolbox): rows are
    individuals, columns 0.2 - xi, xi - 0.4, sigma_Fd - G/3."""
    xi = metrics["xi"]
    return np.column_stack([XI_MIN - xi, xi - XI_MAX, -metrics["g3_margin_n"]])


class EhaProblem(Problem):
    """A, q, ke -> objectives and eq (30) constraints, one batch per population.

    objectives "ga": minimise -sigma_Preg (the paper's single objective);
    "nsga2": minimise [sigma_a, -sigma_Preg]."""

    def __init__(self, base: ParamSet, evaluation: Evaluation | Sequence[Evaluation], executor: Executor, *,
                 objectives: str = "ga", bounds: dict[str, tuple[float, float]] = DEFAULT_BOUNDS,
                 progress=None) -> None:
        if objectives not in ("ga", "nsga2"):
            raise ValueError(f"objectives must be 'ga' or 'nsga2', got {objectives!r}")
        xl = np.array([bounds[v][0] for v in VARIABLES])
        xu = np.array([bounds[v][1] for v in VARIABLES])
        super().__init__(n_var=3, n_obj=1 if objectives == "ga" else 2, n_ieq_constr=3, xl=xl, xu=xu)
        self.base = base
        self.evaluations = [evaluation] if isinstance(evaluation, Evaluation) else list(evaluation)
        durations = {ev.road.duration_s for ev in self.evaluations}
        if len(durations) != 1:
            raise ValueError(f"pooled segments must be equally long, got durations {sorted(durations)}")
        self.executor = executor
        self.objectives = objectives
        self.progress = progress
        self.n_batches = 0
        self.n_sims = 0

    def evaluate_designs(self, x: np.ndarray) -> dict[str, np.ndarray]:
        sets = [with_design(self.base, row) for row in np.atleast_2d(x)]
        parts = self.executor.evaluate_many(sets, self.evaluations, progress=self.progress or (lambda _m: None))
        self.n_batches += 1
        self.n_sims += len(sets) * len(self.evaluations)
        return pool_segments(parts)

    def _evaluate(self, x, out, *args, **kwargs):
        m = self.evaluate_designs(x)
        if self.objectives == "ga":
            f = -m["sigma_preg"][:, None]
        else:
            f = np.column_stack([m["sigma_a"], -m["sigma_preg"]])
        g = constraint_matrix(m)
        # a design whose motion ran away (NaN metrics) is the worst infeasible design there is
        bad = ~np.isfinite(np.column_stack([f, g])).all(axis=1)
        f[bad] = DIVERGED_PENALTY
        g[bad] = DIVERGED_PENALTY
        out["F"], out["G"] = f, g


class GenerationLog(Callback):
    """A progress line per generation on stderr and the convergence history."""

    def __init__(self, label: str, stream=sys.stderr) -> None:
        super().__init__()
        self.label = label
        self.stream = stream
        self.t0 = time.perf_counter()
        self.history: list[dict[str, float]] = []

    def notify(self, algorithm) -> None:
        pop = algorithm.pop
        f = pop.get("F")
        cv = pop.get("CV").reshape(-1)
        feasible = cv <= 0.0
        row: dict[str, float] = {"generation": int(algorithm.n_gen), "n_eval": int(algorithm.evaluator.n_eval),
                                 "n_feasible": int(feasible.sum()), "elapsed_s": time.perf_counter() - self.t0}
        if feasible.any():
            row["best_sigma_preg_w"] = float(-f[feasible, -1].min())
            if f.shape[1] == 2:
                row["best_sigma_a_m_s2"] = float(f[feasible, 0].min())
        else:
            row["min_cv"] = float(cv.min())
        self.history.append(row)
        best = (f"best feasible sigma_Preg {row['best_sigma_preg_w']:.3f} W" if feasible.any()
                else f"no feasible individual yet (min CV {row['min_cv']:.3g})")
        print(f"[{self.label}] gen {row['generation']:3d}  evals {row['n_eval']:5d}  feasible "
              f"{row['n_feasible']:3d}/{len(pop)}  {best}  ({row['elapsed_s']:.1f} s)",
              file=self.stream, flush=True)


@dataclass(frozen=True)
class OptimizeSettings:
    pop_size: int = 50
    generations: int = 40
    seed: int = 1
    segments: int = 2


def _design_dict(x: np.ndarray) -> dict[str, float]:
    return {v: float(x[i]) for i, v in enumerate(VARIABLES)}


def _metrics_row(m: dict[str, np.ndarray], i: int) -> dict[str, float]:
    return {k: float(m[k][i]) for k in ("sigma_a", "sigma_fd", "sigma_preg", "eta", "xi", "g3_margin_n")}


def _active_constraints(row: dict[str, float], tol: float = 0.01) -> list[str]:
    """Which eq (30) bounds the optimum sits on (within 1 % of the bound)."""
    out = []
    if row["xi"] - XI_MIN <= tol * XI_MIN:
        out.append("xi >= 0.2")
    if XI_MAX - row["xi"] <= tol * XI_MAX:
        out.append("xi <= 0.4")
    if row["g3_margin_n"] <= tol * (row["sigma_fd"] + row["g3_margin_n"]):
        out.append("sigma_Fd <= G/3")
    return out


def run_ga(problem: EhaProblem, settings: OptimizeSettings, stream=sys.stderr) -> dict[str, Any]:
    """The paper's GA: real-coded (SBX crossover, polynomial mutation, tournament selection),
    constraints by feasibility first (pymoo's default, as Matlab's ga with nonlinear
    constraints treats infeasible points as worse than feasible ones)."""
    from pymoo.algorithms.soo.nonconvex.ga import GA
    from pymoo.optimize import minimize

    log = GenerationLog("ga", stream)
    res = minimize(problem, GA(pop_size=settings.pop_size, eliminate_duplicates=True),
                   ("n_gen", settings.generations), seed=settings.seed, callback=log, verbose=False)
    out: dict[str, Any] = {"pop_size": settings.pop_size, "generations": settings.generations,
                           "seed": settings.seed, "segments": len(problem.evaluations), "n_sims": problem.n_sims,
                           "batches": problem.n_batches, "history": log.history}
    if res.X is None:
        out["feasible"] = False
        return out
    x = np.asarray(res.X, dtype=float).reshape(-1)
    m = problem.evaluate_designs(x[None, :])
    row = _metrics_row(m, 0)
    out.update({"feasible": True, "optimum": _design_dict(x), "metrics": row,
                "active_constraints": _active_constraints(row)})
    return out


def run_nsga2(problem: EhaProblem, settings: OptimizeSettings, stream=sys.stderr) -> dict[str, Any]:
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.optimize import minimize

    log = GenerationLog("nsga2", stream)
    res = minimize(problem, NSGA2(pop_size=settings.pop_size), ("n_gen", settings.generations),
                   seed=settings.seed, callback=log, verbose=False)
    out: dict[str, Any] = {"pop_size": settings.pop_size, "generations": settings.generations,
                           "seed": settings.seed, "n_sims": problem.n_sims, "history": log.history}
    if res.X is None:
        out["front"] = []
        return out
    xs = np.atleast_2d(np.asarray(res.X, dtype=float))
    fs = np.atleast_2d(np.asarray(res.F, dtype=float))
    gs = np.atleast_2d(np.asarray(res.G, dtype=float))
    order = np.argsort(fs[:, 0])
    out["front"] = [{**_design_dict(xs[i]), "sigma_a": float(fs[i, 0]), "sigma_preg": float(-fs[i, 1]),
                     "max_constraint": float(gs[i].max())} for i in order]
    return out


def compare_table1(reference: EhaProblem, ga: dict[str, Any]) -> dict[str, Any]:
    """The GA optimum next to the paper's Table 1, both simulated in ONE batch on the reference
    evaluation (the paper's single 10 s C road), with eq (30) checked there."""
    t1 = np.array([PAPER_TABLE1[v] for v in VARIABLES])
    rows = [t1] + ([np.array([ga["optimum"][v] for v in VARIABLES])] if ga.get("feasible") else [])
    m = reference.evaluate_designs(np.array(rows))
    g = constraint_matrix(m)
    t1_row = _metrics_row(m, 0)
    out: dict[str, Any] = {"reference_road": reference.evaluations[0].road.describe(),
                           "paper_table1": dict(PAPER_TABLE1), "table1_metrics": t1_row,
                           "table1_feasible": bool((g[0] <= 0).all()),
                           "table1_active_constraints": _active_constraints(t1_row)}
    if ga.get("feasible"):
        ga_row = _metrics_row(m, 1)
        out["ga_metrics"] = ga_row
        out["ga_feasible"] = bool((g[1] <= 0).all())
        out["relative_difference_pct"] = {v: 100.0 * (ga["optimum"][v] / PAPER_TABLE1[v] - 1.0) for v in VARIABLES}
        # The electrical damping depends on ke^2 A^2 / q^2 only (eq 18 with kt = ke_SI); a GA
        # that rides the xi bound can trade A, q and ke against each other along that group.
        def grp(d: dict) -> float:
            return (d["ke_v_min_per_rev"] * d["piston_area_m2"] / d["motor_displacement_ml_per_rev"]) ** 2

        out["ke2_a2_over_q2_ratio_to_table1"] = grp(ga["optimum"]) / grp(PAPER_TABLE1)
        out["sigma_preg_gain_over_table1_pct"] = 100.0 * (ga_row["sigma_preg"] / t1_row["sigma_preg"] - 1.0)
    return out


def plot_ga(path: Path, ga: dict[str, Any]) -> None:
    from tools.outputs.plots import new_figure, save_png

    hist = [h for h in ga["history"] if "best_sigma_preg_w" in h]
    fig, axes = new_figure()
    ax = axes[0][0]
    ax.plot([h["generation"] for h in hist], [h["best_sigma_preg_w"] for h in hist], "o-", ms=3)
    ax.set_xlabel("generation")
    ax.set_ylabel("best feasible sigma_Preg (W)")
    ax.set_title("GA convergence (maximise sigma_Preg under eq 30)")
    ax.grid(True, alpha=0.3)
    save_png(fig, path)


def plot_front(path: Path, nsga: dict[str, Any], ga: dict[str, Any] | None, t1: dict[str, Any] | None) -> None:
    from tools.outputs.plots import new_figure, save_png

    fig, axes = new_figure(height_in=4.5)
    ax = axes[0][0]
    front = nsga["front"]
    ax.plot([p["sigma_a"] for p in front], [p["sigma_preg"] for p in front], "o", ms=4,
            label=f"NSGA-II front ({len(front)} points)")
    # all points on the same (pooled-segment) objective: the front's own evaluation
    if ga and ga.get("feasible"):
        ax.plot(ga["metrics"]["sigma_a"], ga["metrics"]["sigma_preg"], "*", ms=12, color="tab:red",
                label="GA optimum")
    if t1 and "table1_objective_metrics" in t1:
        m = t1["table1_objective_metrics"]
        ax.plot(m["sigma_a"], m["sigma_preg"], "s", ms=7, color="tab:green", label="paper Table 1 (our model)")
    ax.set_xlabel("sigma_a, RMS sprung acceleration (m/s^2)  [minimise]")
    ax.set_ylabel("sigma_Preg, RMS regenerated power (W)  [maximise]")
    ax.set_title("Ride comfort against regeneration under eq (30)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save_png(fig, path)


