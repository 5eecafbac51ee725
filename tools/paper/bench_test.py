"""The paper's bench test (section 5.4: 2 Hz / 30 mm sine, 10 s, the EHA before and after the
optimisation) under every reading of what the paper leaves unstated, a search over those
readings designed up front, and per figure the answer (docs/bench-test.md).

A *bench reading* (BenchReading) fixes each unstated choice of the rig (BENCH_FACTORS): where
the sine enters (the vibration table under the tyre; under the wheel with the tyre bypassed;
at the suspension's lower mount), which sprung mass sits on the rig (the quarter car's, or the
rig's own), whether the controller runs or the EHA holds a fixed resistance, the window the
RMS is taken over, and the accelerometer's band limit. Each factor is a flag of
`eha reproduce` (BENCH_FLAGS). Under a reading the undocumented values are calibrated against
Table 2 and the bench test exactly as `eha calibrate` does (tools.paper.calibrate, the same thirteen
values, bounds, residuals and weights), the bench residuals measured on the reading's rig, and
the two bench changes are set beside the paper's.

The search (`make bench-test-search`, tools/paper/bench_test_search.py, never part of `make test`)
follows Table 2's (tools.paper.table2, docs/table2.md#search):
1. today's reading, then one factor at a time from it (every other level of every factor);
2. for each bench figure the two factors that moved it most over their consistent levels, and
   every combination of their other levels: the pairs;
3. per figure the readings that put it within CHANGE_TOLERANCE_PCT of the paper's change with
   both signs right (`reached_by`), else scipy's differential evolution over the calibration
   box under the reading that came closest (`best`, with its `box` and convergence); the same
   optimiser under today's reading for a figure today's calibration misses (`under_today`);
   and for both figures at once (`both`): the readings that put both inside, else the
   optimiser on the larger of the two distances under the reading nearest on it.

The result is one committed JSON file (SEARCH_FILE); tests recompute some of its rows."""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from eha_common.errors import InputError
from plant_sim.params import ParamSet, params_from_dict
from tools.executor import Evaluation, Executor, RoadSpec, require_converged
from tools.paper import table2
from tools.paper.calibrate import DEFAULT_FIT, FIT_PARAMETERS, XI_MAX, XI_MIN, XI_TOL, Calibration, run_calibration
from tools.paper.published import BENCH_KEYS, CHANGE_TOLERANCE_PCT, PAPER_BENCH, bench_road

SEARCH_FILE = Path(__file__).resolve().parents[1] / "data" / "bench_search.json"
SCHEMA = "eha-bench-search"
VERSION = 1

# The rig's stand-ins for what the paper does not describe (docs/bench-test.md#readings).
# A wheel clamped to the table, or the actuator's lower eye bolted to it, moves with the table:
# the contact is modelled as a spring RIGID_CONTACT_N_PER_M, thirteen times the calibrated tyre,
# which puts the contact mode near 45 Hz (wheel) and 100 Hz (lower mount), far above the 2 Hz
# sine, so the wheel or the lower eye follows the table within 0.2 % at 2 Hz.
RIGID_CONTACT_N_PER_M = 2.0e6
LOWER_MOUNT_MASS_KG = 5.0        # the lower eye and the cylinder body that move with the table
SETTLE_S = 5.0                   # "from_5s": the sampling starts 5 s in, as in section 3.2
# accelerometer chains: (first-order high-pass Hz, second-order Butterworth low-pass Hz)
ACCELEROMETER_BANDS = {"none": None, "band_20hz": (0.5, 20.0)}

EXCITATIONS = ("tyre", "wheel", "lower_mount")
CONTROLS = ("controller", "fixed_resistance")
WINDOWS = ("whole", "from_5s")


class BenchReadingError(InputError):
    """A reading of the bench test's unstated choices is invalid (unknown factor or level)."""


# Every factor with its levels; the first level is today's reading.
BENCH_FACTORS: dict[str, tuple] = {
    "excitation": EXCITATIONS,
    "sprung_mass": ("quarter_car", 500.0, 150.0, 50.0),
    "control": CONTROLS,
    "window": WINDOWS,
    "accelerometer": tuple(ACCELEROMETER_BANDS),
}


def _mass_text(v) -> str:
    return v if isinstance(v, str) else f"{v:g}"


# factor -> (flag of `eha reproduce`, how its value is written)
BENCH_FLAGS = {
    "excitation": ("--bench-excitation", str),
    "sprung_mass": ("--bench-sprung-mass", _mass_text),
    "control": ("--bench-control", str),
    "window": ("--bench-window", str),
    "accelerometer": ("--bench-accelerometer", str),
}


def sprung_mass_arg(text: str):
    """--bench-sprung-mass: "quarter_car" or a mass in kg (> 0)."""
    from tools.cliargs import positive_float

    if text == "quarter_car":
        return text
    try:
        return positive_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected quarter_car or a mass in kg > 0, got {text!r}") from None


@dataclass(frozen=True)
class BenchReading:
    """One value for each unstated choice of the bench test; the defaults are today's reading."""
    excitation: str = "tyre"              # where the sine enters (EXCITATIONS)
    sprung_mass: str | float = "quarter_car"  # the quarter car's ms, or the rig's own sprung mass in kg
    control: str = "controller"           # the control law runs, or the EHA holds its passive R
    window: str = "whole"                 # RMS over the 10 s from the start, or over 10 s from 5 s on
    accelerometer: str = "none"           # ACCELEROMETER_BANDS

    def __post_init__(self) -> None:
        for name, levels in BENCH_FACTORS.items():
            v = getattr(self, name)
            free = (name == "sprung_mass" and isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v) and v > 0)
            if v not in levels and not free:
                raise BenchReadingError(f"bench reading {name} = {v!r}: expected one of "
                                        f"{', '.join(map(str, levels))}")

    def changed(self) -> dict[str, Any]:
        base = BenchReading()
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != getattr(base, f.name)}

    def ident(self) -> str:
        return ",".join(f"{k}={_mass_text(v)}" for k, v in self.changed().items()) or "today"

    def flags(self) -> list[str]:
        """The `eha reproduce` flags of this reading (beside the row's calibrated sets)."""
        out = []
        for k, v in self.changed().items():
            flag, fmt = BENCH_FLAGS[k]
            out += [flag, fmt(v)]
        return out

    @property
    def is_today(self) -> bool:
        return not self.changed()

    @property
    def needs_series(self) -> bool:
        return self.window != "whole" or self.accelerometer != "none"

    def road(self, duration_s: float = 10.0, dt_s: float = 1e-3) -> RoadSpec:
        return bench_road(duration_s + (SETTLE_S if self.window == "from_5s" else 0.0), dt_s)

    def policy(self, control_law: str) -> str:
        return control_law if self.control == "controller" else "passive"

    def rig(self, ps: ParamSet) -> ParamSet:
        """The parameter set as it sits on the rig: the sprung mass, and the tyre replaced by the
        table's rigid contact (with the unsprung mass reduced to the lower eye at the lower mount)."""
        qc: dict[str, float] = {}
        if self.sprung_mass != "quarter_car":
            qc["sprung_mass_kg"] = float(self.sprung_mass)
        if self.excitation != "tyre":
            qc["tyre_stiffness_n_per_m"] = RIGID_CONTACT_N_PER_M
        if self.excitation == "lower_mount":
            qc["unsprung_mass_kg"] = LOWER_MOUNT_MASS_KG
        return ps.with_values(quarter_car=qc) if qc else ps


def bench_reading_from_dict(d: dict[str, Any]) -> BenchReading:
    unknown = set(d) - {f.name for f in fields(BenchReading)}
    if unknown:
        raise BenchReadingError(f"bench reading: unknown factor(s) {', '.join(sorted(unknown))}; "
                                f"expected {', '.join(BENCH_FACTORS)}")
    return BenchReading(**d)


# ---------------------------------------------------------------- the rig's measurement

def accelerometer(acc: np.ndarray, band: str, dt_s: float) -> np.ndarray:
    """The accelerometer chain's output for the true x2'' (samples on the last axis): a
    first-order high-pass and a second-order Butterworth low-pass, causal as the analogue
    chain is; "none" is the true acceleration."""
    b = ACCELEROMETER_BANDS[band]
    if b is None:
        return acc
    from scipy.signal import butter, lfilter

    hp, lp = b
    fs = 1.0 / dt_s
    bh, ah = butter(1, hp, btype="highpass", fs=fs)
    bl, al = butter(2, lp, btype="lowpass", fs=fs)
    return lfilter(bl, al, lfilter(bh, ah, acc, axis=-1), axis=-1)


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(x * x, axis=-1))


# at most this many sets per simulate_batch call when the series are kept (memory, not speed)
SERIES_BATCH = 48


def bench_chunk(job: dict[str, Any]) -> dict[str, np.ndarray]:
    """The bench metrics of a chunk of sets (plain data in and out, so a worker can run it):
    each car set's controller gain designed from the car (the firmware does not know the rig),
    the set put on the rig, simulated on the reading's road, and sigma_a and sigma_Preg
    measured through the reading's window and accelerometer."""
    from plant_sim.batch import simulate_batch
    from plant_sim.eha import PlantCoefficients, max_stable_step_s
    from tools.firmware.design import PAPER_WEIGHTS, lqr_gain

    reading = bench_reading_from_dict(job["reading"])
    cars = [params_from_dict(d, source=f"<bench item {i}>") for i, d in enumerate(job["sets"])]
    policy = reading.policy(job["control_law"])
    road_spec = reading.road(job["duration_s"], job["dt_s"])
    road = road_spec.build()
    dt = job["dt_s"]
    keep = bool(job.get("keep_series")) or reading.needs_series
    step = SERIES_BATCH if keep else len(cars)
    out: dict[str, list] = {}
    for a in range(0, len(cars), step):
        part = cars[a:a + step]
        rig = [reading.rig(c) for c in part]
        gain = None if policy == "passive" else np.array([lqr_gain(c.quarter_car, PAPER_WEIGHTS) for c in part])
        substeps = max(1, math.ceil(dt / max_stable_step_s(PlantCoefficients.stack(rig)) - 1e-9))
        res = simulate_batch(rig, road, policy=policy, lqr_gain=gain, dt_s=dt, keep_series=keep, substeps=substeps)
        vals = {k: np.asarray(getattr(res, k), dtype=float) for k in ("sigma_a", "sigma_fd", "sigma_preg", "eta",
                                                                       "xi")}
        for key, arr in res.eta_readings.items():
            vals[f"eta.{key}"] = np.asarray(arr, dtype=float)
        vals["diverged_at_s"] = np.asarray(res.diverged_at_s, dtype=float)
        if keep:
            acc = accelerometer(res.series["sprung_acc_m_s2"], reading.accelerometer, dt)
        if job.get("keep_series"):     # the plots' series: the acceleration as the accelerometer gives it
            vals["series.sprung_acc_m_s2"] = acc
            vals["series.regen_power_w"] = res.series["regen_power_w"]
        if reading.needs_series:
            n0 = int(round(SETTLE_S / dt)) if reading.window == "from_5s" else 0
            ok = np.isnan(vals["diverged_at_s"])
            vals["sigma_a"] = np.where(ok, _rms(acc[:, n0:]), np.nan)
            vals["sigma_preg"] = np.where(ok, _rms(res.series["regen_power_w"][:, n0:]), np.nan)
        vals["substeps"] = np.full(len(part), float(substeps))
        for k, v in vals.items():
            out.setdefault(k, []).append(v)
    return {k: np.concatenate(v) for k, v in out.items()}


def bench_metrics(ex: Executor, sets: Sequence[ParamSet], reading: BenchReading, control_law: str,
                  duration_s: float = 10.0, dt_s: float = 1e-3, keep_series: bool = False) -> dict[str, np.ndarray]:
    """The bench test's metrics of every set under the reading. Today's reading is exactly the
    evaluation `eha calibrate` and `eha reproduce` have always run (the sine under the tyre of the
    quarter car); any other goes through bench_chunk, split over the executor's workers."""
    if reading.is_today:
        return ex.evaluate(list(sets), Evaluation(road=reading.road(duration_s, dt_s), policy=control_law,
                                                  dt_s=dt_s, keep_series=keep_series))
    dicts = [s.to_dict() for s in sets]
    n = max(1, min(len(dicts), ex.parallelism))
    bounds = np.linspace(0, len(dicts), n + 1).round().astype(int)
    jobs = [{"sets": dicts[a:b], "reading": asdict(reading), "control_law": control_law, "duration_s": duration_s,
             "dt_s": dt_s, "keep_series": keep_series} for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    parts = [bench_chunk(jobs[0])] if len(jobs) == 1 else ex.map_calls(bench_chunk, jobs)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def change_pct(before: float, after: float) -> float:
    return 100.0 * (after / before - 1.0) if before != 0 else float("nan")


def bench_block(m: dict[str, np.ndarray], i_before: int, i_after: int, eta_definition: str = "eq22",
                keys: Sequence[str] = ("sigma_a", "sigma_fd", "sigma_preg", "eta")) -> dict[str, Any]:
    """before, after and change_pct of one pair (eta in percent, under the eta reading)."""
    def row(i):
        return {k: (100.0 * float(m[f"eta.{eta_definition}"][i]) if k == "eta" else float(m[k][i])) for k in keys}

    b, a = row(i_before), row(i_after)
    return {"before": b, "after": a, "change_pct": {k: change_pct(b[k], a[k]) for k in keys}}


def bench_pair(ex: Executor, before: ParamSet, after: ParamSet, reading: BenchReading, control_law: str, *,
               duration_s: float = 10.0, dt_s: float = 1e-3, keep_series: bool = False,
               eta_definition: str = "eq22") -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The bench block of `eha reproduce` (before and after in one batch) under the reading, and
    the raw arrays. sigma_a and sigma_Preg are measured as the reading says; sigma_Fd and eta,
    which the bench did not measure, are the simulator's over the whole run."""
    m = bench_metrics(ex, [before, after], reading, control_law, duration_s, dt_s, keep_series)
    require_converged(m, [before.source, after.source], f"bench {reading.ident()}, {control_law}")
    return bench_block(m, 0, 1, eta_definition), m


def judge(change: dict[str, float]) -> dict[str, Any]:
    """Against the paper's bench figures: distance (|ours / paper - 1|, %), signs, the 30 % bands."""
    paper = PAPER_BENCH["change_pct"]
    vs = {k: 100.0 * abs(change[k] / paper[k] - 1.0) if math.isfinite(change[k]) else math.inf for k in BENCH_KEYS}
    signs = {k: bool(math.isfinite(change[k]) and np.sign(change[k]) == np.sign(paper[k])) for k in BENCH_KEYS}
    both = all(signs.values())
    return {"distance_pct": vs, "signs": signs, "all_signs": both,
            "within_band": {k: bool(both and vs[k] <= CHANGE_TOLERANCE_PCT) for k in BENCH_KEYS},
            "max_distance_pct": max(vs.values())}


# ---------------------------------------------------------------- one reading, calibrated

class BenchCalibration(Calibration):
    """`eha calibrate`'s problem with the bench residuals measured on the reading's rig."""

    def __init__(self, *args, bench_reading: BenchReading, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.bench_reading = bench_reading

    def _evaluate(self, flat):
        t2 = self.ex.evaluate(flat, self.t2_ev)
        bench = bench_metrics(self.ex, flat, self.bench_reading, self.policy, self.b_ev.road.duration_s,
                              self.b_ev.dt_s)
        return t2, bench


def bench_values(ex: Executor, reading: BenchReading, pairs: Sequence[tuple[ParamSet, ParamSet]],
                 control_law: str = "paper_rule_literal", with_table2: bool = True) -> list[dict[str, Any]]:
    """The bench block of each (before, after) pair under the reading (one batch), with the pair's
    Table 2 changes and damping ratios (today's Table 2 reading) when `with_table2`."""
    from tools.paper.table2 import Reading, table2_values

    flat = [s for pr in pairs for s in pr]
    m = bench_metrics(ex, flat, reading, control_law)
    t2 = table2_values(ex, Reading(control_law=control_law), pairs, check=False) if with_table2 else None
    out = []
    for j in range(len(pairs)):
        blk = bench_block(m, 2 * j, 2 * j + 1, keys=BENCH_KEYS)
        if t2 is not None:
            blk["table2_change_pct"] = t2[j]["change_pct"]
            blk["xi"] = {"before": t2[j]["before"]["xi"], "after": t2[j]["after"]["xi"]}
        out.append(blk)
    return out


def run_reading(reading: BenchReading, ex: Executor, max_nfev: int = 15) -> dict[str, Any]:
    """Calibrate under the reading (as `eha calibrate` does, from today's calibrated sets, Table 2
    under today's reading) and report its bench changes."""
    from tools.paper.table2 import Reading, bases, sets_from_fitted

    t0 = time.perf_counter()
    t2_reading = Reading()
    b0, a0 = bases(t2_reading)
    cal = BenchCalibration(b0, a0, DEFAULT_FIT, ex, t2_reading.control_law, t2_reading.t2_road(), bench_road(10.0),
                           bench_reading=reading)
    res = run_calibration(cal, max_nfev)
    fitted = res["calibrated"]
    v = bench_values(ex, reading, [sets_from_fitted(t2_reading, fitted)])[0]
    return {
        "id": reading.ident(), "reading": asdict(reading), "flags": reading.flags(), "fitted": fitted,
        "before": v["before"], "after": v["after"], "change_pct": v["change_pct"], **judge(v["change_pct"]),
        "table2_change_pct": v["table2_change_pct"], "xi": v["xi"],
        "calibration": table2.calibration_record(res),
        "elapsed_s": time.perf_counter() - t0,
    }


def run_reading_job(job: dict[str, Any]) -> dict[str, Any]:
    """run_reading for a worker: plain data in, plain data out (each reading on one core)."""
    from tools.executor import InProcessExecutor

    return run_reading(bench_reading_from_dict(job["reading"]), InProcessExecutor(), job["max_nfev"])


# ---------------------------------------------------------------- the search design
# Table 2's design over the bench factors (tools.paper.table2): today and one factor at a time, the
# consistency bound (tools.paper.table2.mark_consistent, used as it is), and the pairs
# of the factors that move each bench figure most.

def ofat_readings() -> list[BenchReading]:
    return table2.ofat_readings(BenchReading(), BENCH_FACTORS)


def movement(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    return table2.movement(rows, BENCH_FACTORS, PAPER_BENCH["change_pct"], bench_reading_from_dict)


def pair_readings(move: dict[str, dict[str, float]]) -> tuple[list[list[str]], list[BenchReading]]:
    return table2.pair_readings(move, 2, BENCH_FACTORS, BenchReading())


# ---------------------------------------------------------------- per figure, the answer

def reached_by(rows: Sequence[dict[str, Any]], key: str) -> list[str]:
    """The consistent readings that put `key` within the band with both signs right."""
    return [r["id"] for r in rows if r["consistent"] and r["within_band"][key]]


def both_reached_by(rows: Sequence[dict[str, Any]]) -> list[str]:
    return [r["id"] for r in rows if r["consistent"] and all(r["within_band"].values())]


def closest_row(rows: Sequence[dict[str, Any]], key: str) -> dict[str, Any]:
    """The consistent row nearest the paper on `key` ("both": on the larger of the two
    distances), among those with both signs right if any."""
    rows = [r for r in rows if r["consistent"]]
    pool = [r for r in rows if r["all_signs"]] or list(rows)
    return min(pool, key=lambda r: r["max_distance_pct"] if key == "both" else r["distance_pct"][key])


def optimise(ex: Executor, row: dict[str, Any], key: str, *, popsize: int = 6, maxiter: int = 20, seed: int = 1,
             progress=lambda _m: None) -> dict[str, Any]:
    """Over the calibration box, under the row's bench reading (Table 2 under today's): the
    admissible set (both bench signs right, both damping ratios of eq (30) inside 0.2..0.4 on
    Table 2's road) that brings `key`'s bench change nearest the paper ("both": the larger of the
    two distances). scipy's differential evolution, the population in one batch per road per
    generation, seeded with the row's calibrated values."""
    from tools.paper.table2 import Reading, sets_from_fitted, table2_values

    reading = bench_reading_from_dict(row["reading"])
    t2r = Reading()
    params = [FIT_PARAMETERS[k] for k in DEFAULT_FIT]
    lo = np.array([p.lo for p in params])
    hi = np.array([p.hi for p in params])
    paper = PAPER_BENCH["change_pct"]
    n_sims = [0]

    def fitted_of(u):
        return {p.key: float(lo[i] + u[i] * (hi[i] - lo[i])) for i, p in enumerate(params)}

    def objective(u: np.ndarray) -> np.ndarray:
        u = u[:, None] if u.ndim == 1 else u
        pairs = [sets_from_fitted(t2r, fitted_of(u[:, s])) for s in range(u.shape[1])]
        flat = [s for pr in pairs for s in pr]
        m = bench_metrics(ex, flat, reading, t2r.control_law)
        xi = table2_values(ex, t2r, pairs, check=False)
        n_sims[0] += 4 * len(pairs)
        f = np.empty(len(pairs))
        for s in range(len(pairs)):
            ch = {k: change_pct(float(m[k][2 * s]), float(m[k][2 * s + 1])) for k in BENCH_KEYS}
            if not all(math.isfinite(ch[k]) for k in BENCH_KEYS):
                f[s] = 1e3
                continue
            wrong = sum(1 for k in BENCH_KEYS if np.sign(ch[k]) != np.sign(paper[k]))
            xi_pen = sum(max(0.0, XI_MIN - xi[s][w]["xi"]) + max(0.0, xi[s][w]["xi"] - XI_MAX)
                         for w in ("before", "after"))
            dist = {k: abs(ch[k] / paper[k] - 1.0) for k in BENCH_KEYS}
            f[s] = (max(dist.values()) if key == "both" else dist[key]) + 10.0 * wrong + xi_pen / XI_TOL
        return f

    x0 = np.array([(row["fitted"][p.key] - p.lo) / (p.hi - p.lo) for p in params])
    res, conv = table2.evolve(objective, x0, popsize=popsize, maxiter=maxiter, seed=seed,
                              label=f"{key} under {row['id']}", progress=progress)
    best_fitted = fitted_of(res.x)
    v = bench_values(ex, reading, [sets_from_fitted(t2r, best_fitted)], t2r.control_law)[0]
    j = judge(v["change_pct"])
    return {
        "reading": row["id"], "figure": key,
        "paper_change_pct": PAPER_BENCH["change_pct"] if key == "both" else PAPER_BENCH["change_pct"][key],
        "best_change_pct": v["change_pct"] if key == "both" else v["change_pct"][key],
        "best_distance_pct": j["max_distance_pct"] if key == "both" else j["distance_pct"][key],
        "change_pct": v["change_pct"], "distance_pct": j["distance_pct"], "all_signs": j["all_signs"],
        "within_band": all(j["within_band"].values()) if key == "both" else j["within_band"][key],
        "table2_change_pct": v["table2_change_pct"], "xi": v["xi"], "fitted": best_fitted,
        "box": {p.key: [p.lo, p.hi] for p in params},
        "objective": ("max over sigma_a, sigma_Preg of " if key == "both" else "")
        + "|change / paper - 1| + 10 per wrong bench sign + Table 2's xi outside 0.2..0.4 / 0.02",
        "convergence": {**conv, "n_sims": n_sims[0]},
    }


BEST_KEYS = ("reading", "best_change_pct", "best_distance_pct", "change_pct", "distance_pct", "all_signs", "xi",
             "within_band", "table2_change_pct", "fitted", "convergence")


def feasibility(rows: Sequence[dict[str, Any]], optimised: dict[str, dict[str, Any]],
                under_today: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """Per bench figure, and for both at once ("both"): `reached_by` (consistent readings inside
    the band, both signs right) or the optimiser's `best` and its `box`; `under_today` where
    today's reading misses and the optimiser ran under it."""
    out: dict[str, Any] = {}
    for k in (*BENCH_KEYS, "both"):
        by = both_reached_by(rows) if k == "both" else reached_by(rows, k)
        near = closest_row(rows, k)
        entry: dict[str, Any] = {
            "paper_change_pct": PAPER_BENCH["change_pct"] if k == "both" else PAPER_BENCH["change_pct"][k],
            "closest_reading": near["id"],
            "closest_change_pct": near["change_pct"] if k == "both" else near["change_pct"][k],
            "closest_distance_pct": near["max_distance_pct"] if k == "both" else near["distance_pct"][k]}
        out[k] = table2.answer_entry(entry, k, by, optimised, under_today, BEST_KEYS)
    return out


# ---------------------------------------------------------------- the committed file

def load_search(path: Path = SEARCH_FILE) -> dict[str, Any]:
    return table2.load_search(path, SCHEMA, VERSION, "the bench test search results")


def readings_summary(d: dict[str, Any]) -> list[dict[str, Any]]:
    """bench.readings of `eha reproduce --json`: each searched reading with its two changes."""
    return [{"id": r["id"], "stage": r["stage"], "flags": r["flags"], "change_pct": r["change_pct"],
             "all_signs": r["all_signs"], "within_band": r["within_band"], "consistent": r["consistent"],
             "calibration_cost": r["calibration"]["cost"]} for r in d["rows"]]
