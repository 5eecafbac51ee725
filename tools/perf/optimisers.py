"""Benchmarks of the offline tools for `make bench`:

* ga_seconds: the full default GA of `eha optimize` (population 50, 40 generations, the
  objective pooled over 2 x 5 s of C road at 1 ms, the paper's literal rule) on 2 cores: a
  LocalCluster of 2 worker processes on 127.0.0.1, each generation one batch per road
  segment, the two segments at once. Target <= 30 s.
  The cluster start-up is reported separately (ga_cluster_start_seconds).
* sweep_sims_per_second: simulations per second of a batched sweep (the sensitivity sweep,
  27 sets x 10 s) in this process, and the same over the 2-worker cluster."""

from __future__ import annotations

import io
import time
from typing import Callable

import numpy as np

from plant_sim.params import load_params
from tools.executor import DaskExecutor, Evaluation, InProcessExecutor, RoadSpec
from tools.paper.optimize import EhaProblem, OptimizeSettings, run_ga, segment_evaluations
from tools.paper.sensitivity import sweep


def run(progress: Callable[[str], None]) -> dict[str, float]:
    base = load_params("calibrated")
    ev = Evaluation(road=RoadSpec(kind="iso8608", duration_s=10.0, dt_s=1e-3, road_class="C", speed_m_s=20.0,
                                  seed=1), policy="paper_rule_literal", dt_s=1e-3)
    figures: dict[str, float] = {}

    factors = np.linspace(0.8, 1.2, 9)
    inproc = InProcessExecutor()
    t0 = time.perf_counter()
    sweep(inproc, base, ev, factors)
    dt_in = time.perf_counter() - t0
    figures["sweep_sims_per_second"] = 3 * len(factors) / dt_in
    progress(f"sensitivity sweep in-process: {3 * len(factors)} sims in {dt_in:.2f} s")

    t0 = time.perf_counter()
    with DaskExecutor(workers=2) as ex:
        figures["ga_cluster_start_seconds"] = time.perf_counter() - t0
        # first task on a fresh worker pays its imports (numpy, scipy, control): not a sweep cost
        ex.evaluate_many([base], [Evaluation(road=RoadSpec(duration_s=0.05, seed=s), dt_s=1e-3) for s in (1, 2)])
        t0 = time.perf_counter()
        sweep(ex, base, ev, factors)
        dt_dask = time.perf_counter() - t0
        figures["sweep_sims_per_second_dask2"] = 3 * len(factors) / dt_dask
        progress(f"sensitivity sweep on 2 workers: {dt_dask:.2f} s")
        settings = OptimizeSettings(pop_size=50, generations=40, seed=1, segments=2)
        evs = segment_evaluations(10.0, 1e-3, 1, "paper_rule_literal", settings.segments)
        problem = EhaProblem(base, evs, ex, objectives="ga")
        log = io.StringIO()
        t0 = time.perf_counter()
        ga = run_ga(problem, settings, stream=log)
        figures["ga_seconds"] = time.perf_counter() - t0
        figures["ga_simulations"] = float(ga["n_sims"])
        if ga.get("feasible"):
            figures["ga_best_sigma_preg_w"] = ga["metrics"]["sigma_preg"]
        progress(f"GA pop 50 x 40 generations on 2 workers: {figures['ga_seconds']:.1f} s, {ga['n_sims']} sims")
    return figures
