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

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from pymoo.core.callback import Callback
from pymoo.core.problem import Problem

from plant_sim.errors import InputError
from plant_sim.fileio import write_json_atomic
from plant_sim.params import ParamSet, load_params
from tools.executor import (POLICIES, Evaluation, Executor, RoadSpec, add_executor_arguments,
                            check_executor_args, executor_from_args)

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
            out["F"] = -m["sigma_preg"][:, None]
        else:
            out["F"] = np.column_stack([m["sigma_a"], -m["sigma_preg"]])
        out["G"] = constraint_matrix(m)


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
        grp = lambda d: (d["ke_v_min_per_rev"] * d["piston_area_m2"] / d["motor_displacement_ml_per_rev"]) ** 2
        out["ke2_a2_over_q2_ratio_to_table1"] = grp(ga["optimum"]) / grp(PAPER_TABLE1)
        out["sigma_preg_gain_over_table1_pct"] = 100.0 * (ga_row["sigma_preg"] / t1_row["sigma_preg"] - 1.0)
    return out


def plot_ga(path: Path, ga: dict[str, Any]) -> None:
    from tools.plots import new_figure, save_png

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
    from tools.plots import new_figure, save_png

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


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def add_simulation_arguments(p: argparse.ArgumentParser, *, duration_s: float = 10.0) -> None:
    """Flags shared by the tools that run Table 2's scenario (C road, 20 m/s)."""
    p.add_argument("--duration", type=_positive_float, default=duration_s, metavar="S",
                   help=f"simulated time per evaluation (default {duration_s:g} s, the paper's)")
    p.add_argument("--dt", type=_positive_float, default=1e-3, metavar="S", help="time step (default 1e-3 s)")
    p.add_argument("--road-seed", type=int, default=1, help="seed of the ISO 8608 road (default 1)")
    p.add_argument("--policy", choices=POLICIES, default="paper_rule_literal",
                   help="control policy (default: the paper's literal switching rule)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", default="calibrated",
                   help="base parameter set (name in plant_sim/data or a TOML path); A, q, ke are optimised "
                        "(default: calibrated)")
    p.add_argument("--algorithm", choices=("ga", "nsga2", "both"), default="both")
    p.add_argument("--pop-size", type=_positive_int, default=50)
    p.add_argument("--generations", type=_positive_int, default=40)
    p.add_argument("--seed", type=int, default=1, help="GA/NSGA-II seed (default 1)")
    p.add_argument("--segments", type=_positive_int, default=2,
                   help="road realisations the objective is pooled over, each duration/K long (default 2)")
    add_simulation_arguments(p)
    p.add_argument("--json", metavar="OUT", help="write the results as JSON")
    p.add_argument("--plots", metavar="DIR", help="write ga_convergence.png and pareto_front.png here")
    add_executor_arguments(p)


def run(args: argparse.Namespace) -> int:
    if args.pop_size < 4:
        raise InputError(f"--pop-size {args.pop_size}: expected >= 4 (the paper's GA uses >= 50)")
    check_executor_args(args)
    evs = segment_evaluations(args.duration, args.dt, args.road_seed, args.policy, args.segments)
    base = load_params(args.params)
    reference_ev = Evaluation(road=RoadSpec(kind="iso8608", duration_s=args.duration, dt_s=args.dt, road_class="C",
                                            speed_m_s=20.0, seed=args.road_seed), policy=args.policy, dt_s=args.dt)
    settings = OptimizeSettings(args.pop_size, args.generations, args.seed, args.segments)
    report: dict[str, Any] = {"params": base.source, "params_hash": base.hash, "policy": args.policy,
                              "objective_roads": [ev.road.describe() for ev in evs],
                              "road": reference_ev.road.describe(),
                              "bounds": {k: list(v) for k, v in DEFAULT_BOUNDS.items()}}
    t0 = time.perf_counter()
    with executor_from_args(args) as ex:
        report["executor"] = ex.describe()
        print(f"[optimize] {ex.describe()}; objective pooled over {len(evs)} x {evs[0].road.duration_s:g} s of "
              f"C road; policy {args.policy}", file=sys.stderr)
        reference = EhaProblem(base, reference_ev, ex, objectives="ga")
        ga = None
        if args.algorithm in ("ga", "both"):
            ga_problem = EhaProblem(base, evs, ex, objectives="ga")
            ga = run_ga(ga_problem, settings)
            report["ga"] = ga
            report["table1"] = compare_table1(reference, ga)
            t1 = np.array([[PAPER_TABLE1[v] for v in VARIABLES]])
            report["table1"]["table1_objective_metrics"] = _metrics_row(ga_problem.evaluate_designs(t1), 0)
        if args.algorithm in ("nsga2", "both"):
            report["nsga2"] = run_nsga2(EhaProblem(base, evs, ex, objectives="nsga2"), settings)
    report["elapsed_s"] = time.perf_counter() - t0
    _print_report(report)
    if args.plots:
        out = Path(args.plots)
        if ga is not None and ga["history"]:
            plot_ga(out / "ga_convergence.png", ga)
        if "nsga2" in report and report["nsga2"]["front"]:
            plot_front(out / "pareto_front.png", report["nsga2"], ga, report.get("table1"))
    if args.json:
        write_json_atomic(args.json, report)
    return 0


def _print_report(r: dict[str, Any]) -> None:
    print(f"base set {r['params']} (hash {r['params_hash']}), policy {r['policy']}, {r['road']}")
    ga = r.get("ga")
    if ga is not None:
        if not ga.get("feasible"):
            print("GA: no feasible design found under eq (30)")
        else:
            t1 = r["table1"]
            print(f"GA optimum (pop {ga['pop_size']}, {ga['generations']} generations, seed {ga['seed']}, "
                  f"{ga['n_sims']} simulations):")
            print(f"  {'variable':32s} {'GA':>12s} {'Table 1':>12s} {'diff %':>8s}")
            for v in VARIABLES:
                print(f"  {v:32s} {ga['optimum'][v]:12.4g} {PAPER_TABLE1[v]:12.4g} "
                      f"{t1['relative_difference_pct'][v]:+8.1f}")
            m, tm = t1["ga_metrics"], t1["table1_metrics"]
            print(f"  metrics on {t1['reference_road']}:")
            print(f"  {'metric':32s} {'GA':>12s} {'Table 1':>12s}")
            for k in ("sigma_a", "sigma_fd", "sigma_preg", "eta", "xi", "g3_margin_n"):
                print(f"  {k:32s} {m[k]:12.4g} {tm[k]:12.4g}")
            print(f"  active constraints at the GA optimum: {', '.join(ga['active_constraints']) or 'none'}; "
                  f"GA optimum feasible on the reference road: {t1['ga_feasible']}; Table 1 feasible in our "
                  f"model: {t1['table1_feasible']} ({', '.join(t1['table1_active_constraints']) or 'inside'})")
            print(f"  (ke A / q)^2 of the GA optimum / Table 1's: {t1['ke2_a2_over_q2_ratio_to_table1']:.3f}; "
                  f"sigma_Preg {t1['sigma_preg_gain_over_table1_pct']:+.1f} % over Table 1")
    nsga = r.get("nsga2")
    if nsga is not None:
        front = nsga["front"]
        print(f"NSGA-II front: {len(front)} non-dominated feasible designs")
        if front:
            print(f"  sigma_a {front[0]['sigma_a']:.4g} .. {front[-1]['sigma_a']:.4g} m/s^2, "
                  f"sigma_Preg {front[0]['sigma_preg']:.4g} .. {front[-1]['sigma_preg']:.4g} W")
    print(f"elapsed {r['elapsed_s']:.1f} s on {r['executor']}")
