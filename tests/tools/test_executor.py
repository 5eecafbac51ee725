"""The executor: the Dask path (a LocalCluster of 2 worker processes on 127.0.0.1, and the
same cluster reached by scheduler address) gives the serial numbers for the same seed, for a
plain batch and for a whole seeded GA; bad addresses and worker counts are input errors."""

from __future__ import annotations

import io

import numpy as np
import pytest

from plant_sim.params import load_params
from tools.executor import METRICS, DaskExecutor, Evaluation, ExecutorError, InProcessExecutor, RoadSpec
from tools.paper.optimize import EhaProblem, OptimizeSettings, pool_segments, run_ga, segment_evaluations

EV = Evaluation(road=RoadSpec(kind="iso8608", duration_s=1.0, dt_s=1e-3, seed=3), policy="paper_rule_literal")


@pytest.fixture(scope="module")
def cluster():
    with DaskExecutor(workers=2) as ex:
        yield ex


def _sets(n: int):
    base = load_params("paper_table1")
    return [base.with_values(eha={"piston_area_m2": float(a)}, generator={"ke_v_min_per_rev": float(k)})
            for a, k in zip(np.linspace(6.0e-4, 9.0e-4, n), np.linspace(7e-3, 9.5e-3, n))]


def test_cluster_is_local_and_split_in_two(cluster):
    assert cluster.parallelism == 2
    assert "127.0.0.1" in cluster.describe()


def test_dask_batch_equals_serial(cluster):
    sets = _sets(5)
    serial = InProcessExecutor().evaluate(sets, EV)
    lines = []
    dist = cluster.evaluate(sets, EV, progress=lines.append)
    assert len(lines) == 2  # one progress line per chunk
    for k in METRICS:
        assert dist[k].shape == (5,)
        np.testing.assert_allclose(dist[k], serial[k], rtol=1e-12, atol=0, err_msg=k)
    # the sets differ, so equality above is not the trivial "all the same number"
    assert np.ptp(serial["sigma_preg"]) > 0


def test_scheduler_address_path_equals_serial(cluster):
    sets = _sets(3)
    with DaskExecutor(address=cluster.scheduler_address) as remote:
        assert remote.parallelism == 2
        dist = remote.evaluate(sets, EV)
    serial = InProcessExecutor().evaluate(sets, EV)
    for k in METRICS:
        np.testing.assert_allclose(dist[k], serial[k], rtol=1e-12, atol=0, err_msg=k)


def test_evaluate_many_runs_roads_concurrently_and_matches_serial(cluster):
    sets = _sets(4)
    evs = [Evaluation(road=RoadSpec(kind="iso8608", duration_s=0.5, seed=s), policy="paper_rule_literal")
           for s in (1, 2)]
    lines = []
    dist = cluster.evaluate_many(sets, evs, progress=lines.append)
    assert len(lines) == 2  # two workers, two roads: one whole batch per road
    serial = InProcessExecutor().evaluate_many(sets, evs)
    for d, s in zip(dist, serial):
        for k in METRICS:
            np.testing.assert_allclose(d[k], s[k], rtol=1e-12, atol=0, err_msg=k)
    assert not np.allclose(serial[0]["sigma_a"], serial[1]["sigma_a"])  # different roads


def test_seeded_ga_same_on_dask_and_serial(cluster):
    base = load_params("paper_table1")
    evs = segment_evaluations(1.0, 1e-3, 2, "paper_rule_literal", 2)
    settings = OptimizeSettings(pop_size=6, generations=2, seed=7)
    a = run_ga(EhaProblem(base, evs, InProcessExecutor()), settings, stream=io.StringIO())
    b = run_ga(EhaProblem(base, evs, cluster), settings, stream=io.StringIO())
    assert a["feasible"] == b["feasible"]
    # every generation's figures (feasible count, best sigma_Preg or the least constraint
    # violation), not only what exists when a design is feasible: the same seed on Dask and in
    # this process must be the same search, feasible or not
    def searched(r):
        return [{k: v for k, v in h.items() if k != "elapsed_s"} for h in r["history"]]
    assert searched(a) == searched(b) and len(searched(a)) == 2
    assert all(("best_sigma_preg_w" in h) or ("min_cv" in h and h["min_cv"] > 0) for h in searched(a))
    assert a.get("optimum") == b.get("optimum")


def test_pooled_segments_equal_the_rms_of_the_joined_records():
    sets = _sets(2)
    evs = [Evaluation(road=RoadSpec(kind="iso8608", duration_s=0.5, seed=s), policy="paper_rule_literal",
                      keep_series=True) for s in (4, 5)]
    parts = InProcessExecutor().evaluate_many(sets, evs)
    pooled = pool_segments(parts)
    for name, series in (("sigma_a", "series.sprung_acc_m_s2"), ("sigma_fd", "series.tyre_dynamic_force_n"),
                         ("sigma_preg", "series.regen_power_w")):
        joined = np.concatenate([p[series] for p in parts], axis=1)
        np.testing.assert_allclose(pooled[name], np.sqrt(np.mean(joined ** 2, axis=1)), rtol=1e-9, err_msg=name)


@pytest.mark.parametrize("address", ["http://127.0.0.1:8786", "127.0.0.1:8786", "tcp://127.0.0.1:99999", "tcp://:1"])
def test_bad_scheduler_address_is_input_error(address):
    with pytest.raises(ExecutorError, match="--scheduler"):
        DaskExecutor(address=address)


def test_unreachable_scheduler_is_input_error():
    # port 9 (discard) on loopback: nothing listens there in the test environment
    with pytest.raises(ExecutorError, match="cannot connect"):
        DaskExecutor(address="tcp://127.0.0.1:9", connect_timeout_s=1.0)


def test_zero_workers_is_input_error():
    with pytest.raises(ExecutorError, match="--workers"):
        DaskExecutor(workers=0)
