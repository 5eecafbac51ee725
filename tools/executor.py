"""One executor interface for batched evaluations of parameter sets.

What is evaluated is an `Evaluation` (road, control policy, time step, whether to keep the
series); where it is evaluated is an `Executor`: `InProcessExecutor` (default, one
`simulate_batch` call per evaluation for the whole batch), or `DaskExecutor` (a Dask
scheduler given by address, or a LocalCluster of N worker processes started and stopped
here, bound to 127.0.0.1), which runs evaluations concurrently and splits a batch into
chunks when there are more worker threads than evaluations.

The base class owns what every executor shares (chunking, reassembly in order, progress);
each backend implements one primitive, `_run_jobs`. Workers receive plain data (the
parameter sets as validated dicts and a road *specification*), rebuild and validate them, and
return plain numpy arrays, so a worker never trusts more than a dict of numbers.

Chunking does not change results: each parameter set is simulated independently on the same
seeded road, so the Dask path gives the serial numbers (tests/tools/test_executor.py)."""

from __future__ import annotations

import functools
import math
import re
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from eha_common.errors import InputError, SimulationDivergedError
from plant_sim.batch import POLICIES
from plant_sim.metrics import METRIC_NAMES
from plant_sim.params import ParamSet, QuarterCarParams, params_from_dict

# The scalar metrics every evaluation returns, shape (P,) each (the evaluation contract of this
# module): the paper's six, then the comfort and energy figures added beside them (plant_sim.metrics).
METRICS = METRIC_NAMES
ROAD_KINDS = ("iso8608", "sine")

Progress = Callable[[str], None]


# The workers of a LocalCluster started here run long pure-Python calls (a campaign scenario, a
# batch simulation) in a thread beside the worker's event loop, which takes the interpreter lock
# each time it wakes: by default every 20 ms for a health check, every 10 ms to sample a profile,
# every 100 ms for memory. With those, a campaign scenario took 15-20 % longer in a worker than
# in this process (2 cores, make bench); these intervals give the call the lock back. A cluster
# given by --scheduler keeps its own configuration.
QUIET_WORKER_CONFIG = {
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.profile.enabled": False,
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
}


class ExecutorError(InputError):
    """A bad executor request from the user (scheduler address, worker count)."""


def require_converged(metrics: dict[str, np.ndarray], names: Sequence[str], what: str) -> None:
    """Raise, naming the set and the time, if any set of a report's batch diverged."""
    t = metrics["diverged_at_s"]
    bad = np.flatnonzero(np.isfinite(t))
    if bad.size:
        i = int(bad[0])
        raise SimulationDivergedError(f"{what}: parameter set {names[i]} diverged at t = {t[i]:.3f} s "
                                      f"(runaway motion; the paper_literal form's v^2 term does this on rebound)")


def _no_progress(_msg: str) -> None:
    return None


@dataclass(frozen=True)
class RoadSpec:
    """A road described by numbers, so it can travel to a worker and be rebuilt there.

    kind "iso8608": docs/physics.md#item-1 filtered white noise (road_class, speed_m_s, seed);
    kind "sine": the bench test's displacement input z = amplitude sin(2 pi f t)."""
    kind: str = "iso8608"
    duration_s: float = 10.0
    dt_s: float = 1e-3
    road_class: str = "C"
    speed_m_s: float = 20.0
    seed: int = 1
    amplitude_m: float = 0.03
    frequency_hz: float = 2.0
    # the readings of eq (3) the paper leaves open (plant_sim.road.iso8608_road, docs/table2.md#readings)
    convention: str = "erratum1"
    n0_per_m: float = 0.1
    n00_per_m: float = 0.011
    g0_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in ROAD_KINDS:
            raise InputError(f"road kind {self.kind!r}: expected one of {', '.join(ROAD_KINDS)}")
        from plant_sim.road import CONVENTIONS

        if self.convention not in CONVENTIONS:
            raise InputError(f"road convention {self.convention!r}: expected one of {', '.join(CONVENTIONS)}")
        for name in ("n0_per_m", "g0_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"road {name} = {v!r}: expected a finite number > 0")
        if not (isinstance(self.n00_per_m, (int, float)) and math.isfinite(self.n00_per_m) and self.n00_per_m >= 0):
            raise InputError(f"road n00_per_m = {self.n00_per_m!r}: expected a finite number >= 0")
        for name in ("duration_s", "dt_s", "speed_m_s", "amplitude_m", "frequency_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"road {name} = {v!r}: expected a finite number > 0")
        if self.dt_s >= self.duration_s:
            raise InputError(f"road dt_s = {self.dt_s}: expected < duration_s = {self.duration_s}")

    def build(self):
        return _build_road(self)

    def describe(self) -> str:
        if self.kind == "iso8608":
            extra = "".join(f", {label} {getattr(self, name)!s}" for name, label, default in (
                ("convention", "white noise", "erratum1"), ("n0_per_m", "n0", 0.1), ("n00_per_m", "n00", 0.011),
                ("g0_scale", "G0 x", 1.0)) if getattr(self, name) != default)
            return (f"ISO 8608 class {self.road_class}, {self.speed_m_s:g} m/s, {self.duration_s:g} s, "
                    f"seed {self.seed}{extra}")
        return f"sine {self.frequency_hz:g} Hz / {self.amplitude_m * 1e3:g} mm, {self.duration_s:g} s"


@functools.lru_cache(maxsize=8)
def _build_road(spec: RoadSpec):
    # Imported here so that importing this module (e.g. for --help) stays cheap.
    from plant_sim import road as road_mod

    if spec.kind == "iso8608":
        return road_mod.iso8608_road(spec.road_class, spec.speed_m_s, spec.duration_s, spec.dt_s, spec.seed,
                                     convention=spec.convention, n0_per_m=spec.n0_per_m, n00_per_m=spec.n00_per_m,
                                     g0_scale=spec.g0_scale)
    return road_mod.sine_road(spec.amplitude_m, spec.frequency_hz, spec.duration_s, spec.dt_s)


@dataclass(frozen=True)
class Evaluation:
    """What to simulate for every parameter set of a batch.

    The LQR gain (paper eq 23-28 with the paper's weights) is designed per set from its own
    quarter car, because calibration moves ms, mu and kt; policies that do not use it ignore it."""
    road: RoadSpec = RoadSpec()
    policy: str = "paper_rule_literal"
    dt_s: float = 1e-3
    resistance_ohm: float | None = None
    keep_series: bool = False

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise InputError(f"policy {self.policy!r}: expected one of {', '.join(POLICIES)}")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise InputError(f"dt_s = {self.dt_s!r}: expected a finite number > 0")
        if self.resistance_ohm is not None and not (math.isfinite(self.resistance_ohm) and self.resistance_ohm >= 0):
            raise InputError(f"resistance_ohm = {self.resistance_ohm!r}: expected a finite number >= 0")


@functools.lru_cache(maxsize=256)
def _paper_lqr_gain(qc: QuarterCarParams) -> tuple[float, ...]:
    from tools.firmware.design import PAPER_WEIGHTS, lqr_gain

    return tuple(float(k) for k in lqr_gain(qc, PAPER_WEIGHTS))


def evaluate_dicts(param_dicts: Sequence[Mapping[str, Any]], ev: Evaluation) -> dict[str, np.ndarray]:
    """Simulate a chunk; the function a worker runs. Input and output are plain data."""
    from plant_sim.batch import simulate_batch

    sets = [params_from_dict(d, source=f"<batch item {i}>") for i, d in enumerate(param_dicts)]
    gain = None
    if ev.policy != "passive":
        gain = np.array([_paper_lqr_gain(ps.quarter_car) for ps in sets])
    result = simulate_batch(sets, ev.road.build(), policy=ev.policy, lqr_gain=gain,
                            resistance_ohm=ev.resistance_ohm, dt_s=ev.dt_s, keep_series=ev.keep_series)
    out = {name: np.asarray(getattr(result, name), dtype=float) for name in METRICS}
    # a set whose motion ran away has NaN metrics and the time it diverged (NaN otherwise)
    diverged = getattr(result, "diverged_at_s", None)
    out["diverged_at_s"] = np.full(len(sets), np.nan) if diverged is None else np.asarray(diverged, dtype=float)
    for key, arr in (getattr(result, "eta_readings", None) or {}).items():
        out[f"eta.{key}"] = np.asarray(arr, dtype=float)   # eta under each reading (plant_sim.metrics)
    if ev.keep_series:
        for key, arr in (result.series or {}).items():
            out[f"series.{key}"] = np.asarray(arr)
    return out


def _concat(parts: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Chunks back into one batch: per-set arrays are stacked; arrays shared by every set (a
    series' time axis, shape (N,)) are the same in every chunk and kept once."""
    out = {}
    for k, first in parts[0].items():
        shared = k.startswith("series.") and first.ndim == 1
        out[k] = first if shared else np.concatenate([p[k] for p in parts], axis=0)
    return out


class Executor(ABC):
    """Evaluates batches of parameter sets. Use as a context manager: resources it started
    (a LocalCluster's processes) are stopped on exit.

    A simulate_batch call costs nearly the same for 2 sets as for 50 (its time goes into the
    per-step numpy calls, not the width P), so splitting one batch gains little; what uses
    several cores is several *evaluations* at once (e.g. independent road realisations):
    `evaluate_many` runs them concurrently and splits each batch only when workers are left."""

    name = "abstract"

    def evaluate(self, param_sets: Sequence[ParamSet], ev: Evaluation,
                 progress: Progress = _no_progress) -> dict[str, np.ndarray]:
        """Metrics (and `series.*` arrays when ev.keep_series) of every set, in input order."""
        return self.evaluate_many(param_sets, [ev], progress)[0]

    def evaluate_many(self, param_sets: Sequence[ParamSet], evs: Sequence[Evaluation],
                      progress: Progress = _no_progress) -> list[dict[str, np.ndarray]]:
        """The same sets under several evaluations; one result dict per evaluation."""
        if not param_sets:
            raise ValueError("evaluate() needs at least one parameter set")
        if not evs:
            raise ValueError("evaluate_many() needs at least one evaluation")
        dicts = [ps.to_dict() for ps in param_sets]
        per_ev = max(1, min(len(dicts), -(-self.parallelism // len(evs))))
        bounds = np.linspace(0, len(dicts), per_ev + 1).round().astype(int)
        jobs = [(j, dicts[a:b], ev) for j, ev in enumerate(evs)
                for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
        parts = self._run_jobs([(c, ev) for _j, c, ev in jobs], progress)
        return [_concat([part for (j, _c, _e), part in zip(jobs, parts) if j == k]) for k in range(len(evs))]

    def map_calls(self, fn: Callable[[Any], Any], items: Sequence[Any], progress: Progress = _no_progress) -> list:
        """fn(item) for every item, in order; an executor with workers runs them concurrently
        (fn must be a module-level function and items plain data)."""
        out = []
        for i, item in enumerate(items):
            out.append(fn(item))
            progress(f"call {i + 1}/{len(items)} done")
        return out

    def imap_calls(self, fn: Callable[[Any], Any], items: Sequence[Any], stop=None,
                   set_stop: Callable[[Any], None] | None = None) -> Iterator[tuple[int, Any, Exception | None]]:
        """fn(item) for every item, yielded as each call finishes: (index, result, None), or
        (index, None, error) when the call raised (or, with workers, its worker died), so one
        failed call never loses the others. Closing the generator early cancels what has not
        finished (fn must be a module-level function and items plain data).

        `stop` (a hil.host.stopping.StopRequest) ends the calls early: once it is requested no
        call starts and nothing more is yielded. `set_stop(request)` (module-level) makes the
        request visible where the calls run, so that the calls under way end at their own next
        check: here for the whole run; with workers, in every worker process once the stop
        came, and the calls are then waited for (up to STOP_WAIT_S) before what is left is
        cancelled. `set_stop(None)` clears it afterwards."""
        if set_stop is not None:
            set_stop(stop)
        try:
            for i, item in enumerate(items):
                if stop is not None and stop.requested:
                    return
                try:
                    result = fn(item)
                except Exception as exc:   # noqa: BLE001 - handed to the caller with its index
                    yield i, None, exc
                else:
                    yield i, result, None
        finally:
            if set_stop is not None:
                set_stop(None)

    @property
    @abstractmethod
    def parallelism(self) -> int:
        """How many jobs can run at once."""

    @abstractmethod
    def _run_jobs(self, jobs: list[tuple[list[dict], Evaluation]], progress: Progress) -> list[dict]:
        """Evaluate each (chunk, evaluation) job; return the results in job order."""

    def close(self) -> None:
        return None

    def describe(self) -> str:
        return self.name

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class InProcessExecutor(Executor):
    """Every job in this process, one after the other (each a whole batch, vectorised over P)."""

    name = "in-process"

    @property
    def parallelism(self) -> int:
        return 1

    def _run_jobs(self, jobs, progress):
        return [evaluate_dicts(c, ev) for c, ev in jobs]


# a stop request is looked at this often while calls run on workers (s)
STOP_POLL_S = 0.2
# how long the calls under way get to end by themselves after a stop before they are cancelled
STOP_WAIT_S = 30.0

SCHEDULER_ADDRESS_RE = re.compile(r"^tcp://(?P<host>[A-Za-z0-9.\-]+|\[[0-9a-fA-F:]+\]):(?P<port>\d{1,5})$")


class DaskExecutor(Executor):
    """Chunks submitted to a Dask cluster: an existing scheduler (`address`) or a LocalCluster
    of `workers` single-threaded worker processes bound to 127.0.0.1, owned by this object."""

    name = "dask"

    def __init__(self, *, address: str | None = None, workers: int | None = None,
                 connect_timeout_s: float = 10.0) -> None:
        from distributed import Client, LocalCluster

        if (address is None) == (workers is None):
            raise ExecutorError("DaskExecutor needs exactly one of a scheduler address or a worker count")
        self._cluster = None
        if address is not None:
            m = SCHEDULER_ADDRESS_RE.match(address)
            if not m or not 0 < int(m.group("port")) < 65536:
                raise ExecutorError(f"--scheduler {address!r}: expected tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786")
            try:
                self._client = Client(address, timeout=connect_timeout_s)
            except (OSError, TimeoutError) as exc:
                raise ExecutorError(f"--scheduler {address}: cannot connect to a Dask scheduler: {exc}") from None
            self._where = address
        else:
            if workers < 1:
                raise ExecutorError(f"--workers {workers}: expected an integer >= 1")
            # The scheduler always serves HTTP (health, metrics); a random loopback port keeps two
            # clusters on one machine from colliding on 8787.
            import dask

            with dask.config.set(QUIET_WORKER_CONFIG):   # handed on to the workers by their nannies
                self._cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                             host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                             worker_dashboard_address=None)
                self._client = Client(self._cluster)
            self._where = f"LocalCluster of {workers} worker processes at {self._cluster.scheduler_address}"
        self._threads = max(1, sum(self._client.nthreads().values()))

    @property
    def parallelism(self) -> int:
        return self._threads

    @property
    def scheduler_address(self) -> str:
        return self._client.scheduler.address

    def describe(self) -> str:
        return f"dask ({self._where}, {self._threads} worker threads)"

    def _run_jobs(self, jobs, progress):
        from distributed import as_completed

        futures = [self._client.submit(evaluate_dicts, c, ev, pure=False) for c, ev in jobs]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[dict | None] = [None] * len(jobs)
        done = 0
        for fut in as_completed(futures):
            i = index[fut.key]
            results[i] = fut.result()
            done += 1
            progress(f"chunk {done}/{len(jobs)} done ({len(jobs[i][0])} sets, {jobs[i][1].road.describe()})")
        return results  # type: ignore[return-value]

    def map_calls(self, fn, items, progress=_no_progress):
        from distributed import as_completed

        futures = [self._client.submit(fn, item, pure=False) for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[Any] = [None] * len(items)
        for done, fut in enumerate(as_completed(futures), 1):
            results[index[fut.key]] = fut.result()
            progress(f"call {done}/{len(items)} done")
        return results

    def imap_calls(self, fn, items, stop=None, set_stop=None):
        from distributed import wait

        futures = [self._client.submit(fn, item, pure=False) for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        pending = set(futures)
        try:
            while pending:
                if stop is not None and stop.requested:
                    return
                try:
                    # bounded waits, so a stop is seen within STOP_POLL_S, not at the next result
                    done, _ = wait(list(pending), timeout=STOP_POLL_S, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    continue
                for fut in sorted(done, key=lambda f: index[f.key]):
                    pending.discard(fut)
                    try:
                        result = fut.result()
                    except Exception as exc:   # noqa: BLE001 - handed to the caller with its index
                        yield index[fut.key], None, exc
                    else:
                        yield index[fut.key], result, None
        finally:
            left = [f for f in futures if not f.done()]
            if left and set_stop is not None and stop is not None and stop.requested:
                self._stop_calls(left, set_stop, stop)
                left = [f for f in futures if not f.done()]
            if left:
                self._client.cancel(left)

    def _stop_calls(self, left, set_stop, stop) -> None:
        """The stop in every worker process: the calls under way end at their next check (and
        stop what they started), those not begun end at once; then cleared, as the workers of
        an existing scheduler outlive this run."""
        from distributed import wait

        try:
            self._client.run(set_stop, stop)
            try:
                wait(left, timeout=STOP_WAIT_S)
            except TimeoutError:
                pass
            self._client.run(set_stop, None)
        except Exception:   # noqa: BLE001 - a worker gone meanwhile: what is left is cancelled
            pass

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None
