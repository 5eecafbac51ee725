"""`eha optimize`: the paper's GA under eq (30) and an NSGA-II Pareto front (tools.paper.optimize)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from eha_common.errors import InputError
from eha_common.fileio import write_json_atomic
from plant_sim.params import load_params
from tools.cliargs import (
    add_executor_arguments,
    add_simulation_arguments,
    check_executor_args,
    executor_from_args,
    positive_int,
)
from tools.executor import Evaluation, RoadSpec
from tools.paper.optimize import (
    DEFAULT_BOUNDS,
    PAPER_TABLE1,
    VARIABLES,
    EhaProblem,
    OptimizeSettings,
    _metrics_row,
    compare_table1,
    plot_front,
    plot_ga,
    run_ga,
    run_nsga2,
    segment_evaluations,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", default="calibrated",
                   help="base parameter set (name in plant_sim/data or a TOML path); A, q, ke are optimised "
                        "(default: calibrated)")
    p.add_argument("--algorithm", choices=("ga", "nsga2", "both"), default="both")
    p.add_argument("--pop-size", type=positive_int, default=50)
    p.add_argument("--generations", type=positive_int, default=40)
    p.add_argument("--seed", type=int, default=1, help="GA/NSGA-II seed (default 1)")
    p.add_argument("--segments", type=positive_int, default=2,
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
