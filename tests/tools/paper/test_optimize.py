"""The paper's GA and the NSGA-II front on short roads: the GA's optimum satisfies eq (30)
and beats the best feasible design of its initial population; the NSGA-II front is
non-dominated and feasible, checked again by simulating the front's designs afresh."""

from __future__ import annotations

import io

import numpy as np
import pytest

from plant_sim.params import load_params
from tools.commands.optimize import DEFAULT_BOUNDS, VARIABLES, EhaProblem, OptimizeSettings, run_ga, run_nsga2
from tools.executor import Evaluation, InProcessExecutor, RoadSpec
from tools.paper.optimize import constraint_matrix

EV = Evaluation(road=RoadSpec(kind="iso8608", duration_s=1.5, dt_s=1e-3, seed=1), policy="paper_rule_literal")


@pytest.fixture(scope="module")
def base():
    return load_params("calibrated")


@pytest.fixture(scope="module")
def ga(base):
    problem = EhaProblem(base, EV, InProcessExecutor(), objectives="ga")
    return run_ga(problem, OptimizeSettings(pop_size=16, generations=8, seed=3), stream=io.StringIO())


def test_ga_optimum_respects_eq30_and_bounds(ga, base):
    assert ga["feasible"]
    m = ga["metrics"]
    assert 0.2 <= m["xi"] <= 0.4
    assert m["g3_margin_n"] >= 0.0  # sigma_Fd <= G/3
    for v in VARIABLES:
        lo, hi = DEFAULT_BOUNDS[v]
        assert lo <= ga["optimum"][v] <= hi


def test_ga_improves_on_its_initial_population(ga):
    best = [h["best_sigma_preg_w"] for h in ga["history"] if "best_sigma_preg_w" in h]
    assert len(ga["history"]) == 8
    assert best, "no generation had a feasible individual"
    # elitist survival: the best feasible objective never gets worse, and it does improve
    assert all(b2 >= b1 - 1e-12 for b1, b2 in zip(best, best[1:]))
    assert ga["metrics"]["sigma_preg"] > best[0]
    assert ga["metrics"]["sigma_preg"] == pytest.approx(best[-1], rel=1e-12)


def test_one_batch_per_generation(base):
    problem = EhaProblem(base, EV, InProcessExecutor(), objectives="ga")
    res = run_ga(problem, OptimizeSettings(pop_size=8, generations=3, seed=5), stream=io.StringIO())
    # 3 generations + the final re-evaluation of the optimum
    assert problem.n_batches == 3 + (1 if res["feasible"] else 0)


def test_nsga2_front_non_dominated_and_feasible(base):
    problem = EhaProblem(base, EV, InProcessExecutor(), objectives="nsga2")
    res = run_nsga2(problem, OptimizeSettings(pop_size=16, generations=8, seed=4), stream=io.StringIO())
    front = res["front"]
    assert len(front) >= 2
    a = np.array([p["sigma_a"] for p in front])
    p = np.array([p["sigma_preg"] for p in front])
    for i in range(len(front)):
        dominated = (a <= a[i]) & (p >= p[i]) & ((a < a[i]) | (p > p[i]))
        assert not dominated.any(), f"front point {i} is dominated"
    assert all(q["max_constraint"] <= 0.0 for q in front)
    # independent check: simulate the front's designs again
    x = np.array([[q[v] for v in VARIABLES] for q in front])
    m = problem.evaluate_designs(x)
    assert (constraint_matrix(m) <= 0.0).all()
    np.testing.assert_allclose(m["sigma_a"], a, rtol=1e-12)
    np.testing.assert_allclose(m["sigma_preg"], p, rtol=1e-12)
    # a real trade-off: better comfort costs regeneration along the front
    assert np.all(np.diff(p[np.argsort(a)]) > 0)
