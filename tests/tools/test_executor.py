"""The executor: the Dask path (a LocalCluster of 2 worker processes on 127.0.0.1, and the
same cluster reached by scheduler address) gives the serial numbers for the same seed, for a
plain batch and for a whole seeded GA; bad addresses and worker counts are input errors."""

from __future__ import annotations

import numpy as np
import pytest

from plant_sim.params import load_params
from tools.executor import (METRICS, DaskExecutor, Evaluation, ExecutorError, InProcessExecutor, RoadSpec)
from tools.optimize import EhaProblem, OptimizeSettings, run_ga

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


def test_seeded_ga_same_on_dask_and_serial(cluster):
    base = load_params("paper_table1")
    ev = Evaluation(road=RoadSpec(kind="iso8608", duration_s=0.5, dt_s=1e-3, seed=2), policy="paper_rule_literal")
    settings = OptimizeSettings(pop_size=6, generations=2, seed=7)
    import io
    a = run_ga(EhaProblem(base, ev, InProcessExecutor()), settings, stream=io.StringIO())
    b = run_ga(EhaProblem(base, ev, cluster), settings, stream=io.StringIO())
    assert a["feasible"] == b["feasible"]
    assert [h.get("best_sigma_preg_w") for h in a["history"]] == [h.get("best_sigma_preg_w") for h in b["history"]]
    if a["feasible"]:
        assert a["optimum"] == b["optimum"]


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
