"""Table 2 under every reading of the paper: the choices it leaves open, a search over them
designed up front, and per figure the answer (docs/table2.md).

A *reading* fixes each of the paper's unstated choices that move Table 2 (FACTORS): the road
(white-noise variance convention, n0, intensity G0, the low-frequency cut-off of the spectrum),
the definition of eta, the control law, the discharge topology, the "before" parameter set,
the simulation length and the road seed. Each factor is a flag of `eha reproduce`
(READING_FLAGS). Under a reading the undocumented values are calibrated against Table 2 and
the bench test exactly as `eha calibrate` does (tools.paper.calibrate, from the same baseline sets),
and the four relative changes of Table 2 are set beside the paper's.

The search (`make table2-search`, never part of `make test`):
1. today's reading, then one factor at a time from it (every other level of every factor);
2. for each figure the two factors that moved it most (largest |change - today's change| over
   their levels, relative to the paper's change), and every combination of their non-default
   levels: the pairs;
3. per figure: the readings that put it within CHANGE_TOLERANCE_PCT of the paper's change with
   all four signs right (`reached_by`); when there is none, a bounded global optimiser
   (scipy differential evolution) over the calibration box under the reading that came
   closest, for the parameter set that brings that figure nearest the paper with the four
   signs right and eq (30)'s damping ratio kept: `best` with its `box` and convergence.

The result is one committed JSON file (SEARCH_FILE); tests recompute some of its rows."""

from __future__ import annotations

import itertools
import json
import math
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from eha_common.errors import InputError
from plant_sim.metrics import ETA_READINGS
from plant_sim.params import ParamSet, load_params
from tools.executor import Evaluation, Executor, RoadSpec, require_converged
from tools.paper.calibrate import DEFAULT_FIT, FIT_PARAMETERS, XI_MAX, XI_MIN, XI_TOL, Calibration, run_calibration
from tools.paper.published import CHANGE_TOLERANCE_PCT, KEYS, PAPER_TABLE2, bench_road

SEARCH_FILE = Path(__file__).resolve().parents[1] / "data" / "table2_search.json"
SCHEMA = "eha-table2-search"
VERSION = 1

ROAD_INTENSITY = {"geometric_mean": 1.0, "lower_bound": 0.5, "upper_bound": 2.0}   # x class C's G0
ROAD_SPECTRUM = {"iso_cutoff": 0.011, "no_cutoff": 0.0}                             # n00, 1/m
CONTROL_LAWS = ("paper_rule_literal", "paper_rule_rmax", "lqr_clipped")
BEFORE_READINGS = ("fitted", "baseline")
BEFORE_ONLY = ("rotor_j_before", "a_before", "q_before", "ke_before")


class ReadingError(InputError):
    """A reading of the paper's unstated choices is invalid (unknown factor or level)."""


@dataclass(frozen=True)
class Reading:
    """One value for each unstated choice; the defaults are today's reading."""
    road_convention: str = "erratum1"     # white-noise variance: 1/dt (docs/physics.md#item-1) or 1/(2 dt) (ISO)
    road_n0: float = 0.1                  # n0 in eq (3), 1/m; 1.0 is eq (3) as printed
    road_intensity: str = "geometric_mean"  # class C's G0: its geometric mean or a class bound
    road_spectrum: str = "iso_cutoff"     # the n00 cut-off of the filter, or ISO's pure n^-2 law
    eta_definition: str = "eq22"          # plant_sim.metrics.ETA_READINGS
    control_law: str = "paper_rule_literal"
    discharge_topology: str = "literal"
    before: str = "fitted"                # before's A, q, ke (and J) fitted, or held at plant_sim/data/before.toml
    duration_s: float = 10.0
    road_seed: int = 1

    def __post_init__(self) -> None:
        for name, levels in FACTORS.items():
            v = getattr(self, name)
            free = ((name in ("duration_s", "road_n0") and isinstance(v, (int, float)) and math.isfinite(v) and v > 0)
                    or (name == "road_seed" and isinstance(v, int) and not isinstance(v, bool) and v >= 0))
            if v not in levels and not free:
                raise ReadingError(f"reading {name} = {v!r}: expected one of {', '.join(map(str, levels))}")

    def t2_road(self, dt_s: float = 1e-3) -> RoadSpec:
        return RoadSpec(kind="iso8608", duration_s=float(self.duration_s), dt_s=dt_s, road_class="C",
                        speed_m_s=20.0, seed=int(self.road_seed), convention=self.road_convention,
                        n0_per_m=float(self.road_n0), n00_per_m=ROAD_SPECTRUM[self.road_spectrum],
                        g0_scale=ROAD_INTENSITY[self.road_intensity])

    def changed(self) -> dict[str, Any]:
        """The factors where this reading differs from today's."""
        base = Reading()
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != getattr(base, f.name)}

    def ident(self) -> str:
        ch = self.changed()
        return ",".join(f"{k}={v}" for k, v in ch.items()) or "today"

    def flags(self) -> list[str]:
        """The `eha reproduce` flags of this reading (beside the row's calibrated sets)."""
        out = []
        for k, v in self.changed().items():
            flag, fmt = READING_FLAGS[k]
            out += [flag, fmt(v)]
        return out


# Every factor with its levels; the first level is today's reading.
FACTORS: dict[str, tuple] = {
    "road_convention": ("erratum1", "iso"),
    "road_n0": (0.1, 1.0),
    "road_intensity": tuple(ROAD_INTENSITY),
    "road_spectrum": tuple(ROAD_SPECTRUM),
    "eta_definition": ETA_READINGS,
    "control_law": CONTROL_LAWS,
    "discharge_topology": ("literal", "bypass"),
    "before": BEFORE_READINGS,
    "duration_s": (10.0, 20.0),
    "road_seed": (1, 2, 3),
}

# factor -> (flag of `eha reproduce`, how its value is written)
READING_FLAGS = {
    "road_convention": ("--road-convention", str),
    "road_n0": ("--road-n0", lambda v: f"{v:g}"),
    "road_intensity": ("--road-intensity", str),
    "road_spectrum": ("--road-spectrum", str),
    "eta_definition": ("--eta-definition", str),
    "control_law": ("--headline-policy", str),
    "discharge_topology": ("--discharge-topology", str),
    "before": ("--before", lambda v: "calibrated_before" if v == "fitted" else "before"),
    "duration_s": ("--duration", lambda v: f"{v:g}"),
    "road_seed": ("--road-seed", str),
}


def reading_from_dict(d: dict[str, Any]) -> Reading:
    unknown = set(d) - {f.name for f in fields(Reading)}
    if unknown:
        raise ReadingError(f"reading: unknown factor(s) {', '.join(sorted(unknown))}; expected {', '.join(FACTORS)}")
    return Reading(**d)


# ---------------------------------------------------------------- one reading, calibrated

def bases(reading: Reading) -> tuple[ParamSet, ParamSet]:
    """The (before, after) sets a reading's calibration starts from: today's calibrated sets
    (plant_sim/data/calibrated*.toml, so a reading near today's converges in a few steps), with
    the reading's topology; with before = "baseline", before's A, q, ke and J are held at
    plant_sim/data/before.toml's (they are not fitted then)."""
    before, after = load_params("calibrated_before"), load_params("calibrated")
    if reading.before == "baseline":
        printed = load_params("before")
        held: dict[str, dict[str, float]] = {}
        for p in (FIT_PARAMETERS[k] for k in BEFORE_ONLY):
            held.setdefault(p.section, {})[p.field] = getattr(getattr(printed, p.section), p.field)
        before = before.with_values(**held)
    if reading.discharge_topology != after.storage.discharge_topology:
        before = before.with_values(storage={"discharge_topology": reading.discharge_topology})
        after = after.with_values(storage={"discharge_topology": reading.discharge_topology})
    return before, after


def fit_list(reading: Reading) -> tuple[str, ...]:
    return tuple(k for k in DEFAULT_FIT if reading.before == "fitted" or k not in BEFORE_ONLY)


def sets_from_fitted(reading: Reading, fitted: dict[str, float]) -> tuple[ParamSet, ParamSet]:
    """The (before, after) sets of a row: the reading's baseline sets with the fitted values."""
    b0, a0 = bases(reading)
    both: dict[str, dict[str, float]] = {}
    only_before: dict[str, dict[str, float]] = {}
    for key, v in fitted.items():
        p = FIT_PARAMETERS[key]
        (only_before if p.scope == "before" else both).setdefault(p.section, {})[p.field] = float(v)
    after = a0.with_values(**both)
    before = b0.with_values(**{s: {**both.get(s, {}), **only_before.get(s, {})} for s in set(both) | set(only_before)})
    return before, after


def table2_values(ex: Executor, reading: Reading, pairs: Sequence[tuple[ParamSet, ParamSet]],
                  check: bool = True) -> list[dict[str, Any]]:
    """Table 2 (before, after, change %) of each (before, after) pair under the reading, one batch."""
    flat = [s for pr in pairs for s in pr]
    m = ex.evaluate(flat, Evaluation(road=reading.t2_road(), policy=reading.control_law))
    if check:
        require_converged(m, [s.source for s in flat], f"{reading.t2_road().describe()}, policy {reading.control_law}")
    eta = m[f"eta.{reading.eta_definition}"]
    out = []
    for j in range(len(pairs)):
        vals = {}
        for w, i in (("before", 2 * j), ("after", 2 * j + 1)):
            vals[w] = {k: float((eta if k == "eta" else m[k])[i]) * (100.0 if k == "eta" else 1.0) for k in KEYS}
            vals[w]["xi"] = float(m["xi"][i])
        vals["change_pct"] = {k: 100.0 * (vals["after"][k] / vals["before"][k] - 1.0) for k in KEYS}
        out.append(vals)
    return out


def judge(change_pct: dict[str, float]) -> dict[str, Any]:
    """Against the paper: each change's distance (|ours / paper - 1|, %), signs, the 30 % bands."""
    paper = PAPER_TABLE2["change_pct"]
    vs = {k: 100.0 * abs(change_pct[k] / paper[k] - 1.0) if math.isfinite(change_pct[k]) else math.inf for k in KEYS}
    signs = {k: bool(math.isfinite(change_pct[k]) and np.sign(change_pct[k]) == np.sign(paper[k])) for k in KEYS}
    all_signs = all(signs.values())
    return {"distance_pct": vs, "signs": signs, "all_signs": all_signs,
            "within_band": {k: bool(all_signs and vs[k] <= CHANGE_TOLERANCE_PCT) for k in KEYS}}


def run_reading(reading: Reading, ex: Executor, max_nfev: int = 40) -> dict[str, Any]:
    """Calibrate under the reading (as `eha calibrate` does) and report its Table 2 changes."""
    t0 = time.perf_counter()
    b0, a0 = bases(reading)
    cal = Calibration(b0, a0, fit_list(reading), ex, reading.control_law, reading.t2_road(), bench_road(10.0),
                      eta_definition=reading.eta_definition)
    res = run_calibration(cal, max_nfev)
    fitted = res["calibrated"]
    vals = table2_values(ex, reading, [sets_from_fitted(reading, fitted)], check=False)[0]
    return {
        "id": reading.ident(), "reading": asdict(reading), "flags": reading.flags(),
        "fitted": fitted, "before": vals["before"], "after": vals["after"], "change_pct": vals["change_pct"],
        **judge(vals["change_pct"]),
        "calibration": calibration_record(res),
        "elapsed_s": time.perf_counter() - t0,
    }


def calibration_record(res: dict[str, Any]) -> dict[str, Any]:
    """What a search row keeps of a calibration (tools.paper.calibrate.run_calibration's result)."""
    return {"cost": res["final_cost"], "initial_cost": res["initial_cost"], "targets_met": res["targets_met"],
            "targets": res["targets"], "residuals": res["final_residuals"], "at_bound": res["at_bound"],
            "nfev": res["nfev"], "njev": res["njev"], "n_sims": res["n_sims"], "status": res["status"],
            "message": res["message"]}


def run_reading_job(job: dict[str, Any]) -> dict[str, Any]:
    """run_reading for a worker: plain data in, plain data out (each reading on one core)."""
    from tools.executor import InProcessExecutor

    return run_reading(reading_from_dict(job["reading"]), InProcessExecutor(), job["max_nfev"])


# ---------------------------------------------------------------- the search design

def ofat_readings(base=None, factors: dict[str, tuple] = FACTORS) -> list:
    """Today's reading (`base`, default Reading()), then every other level of every factor, one
    at a time (tools.paper.bench_test uses the same design over its own factors)."""
    base = Reading() if base is None else base
    out = [base]
    for name, levels in factors.items():
        out += [replace(base, **{name: lv}) for lv in levels[1:]]
    return out


# A reading is consistent with the paper when its calibration gets about as near Table 2's
# absolute values and the bench test as today's does: cost at most this many times today's.
# (A reading the paper's own levels rule out, such as eq (3) without n0, moves every change a
# lot only because nothing can be calibrated under it.)
CONSISTENT_COST_FACTOR = 3.0


def mark_consistent(rows: Sequence[dict[str, Any]]) -> float:
    """Set each row's "consistent" flag (CONSISTENT_COST_FACTOR); returns the cost bound."""
    bound = CONSISTENT_COST_FACTOR * next(r for r in rows if r["id"] == "today")["calibration"]["cost"]
    for r in rows:
        r["consistent"] = bool(r["calibration"]["cost"] <= bound)
    return bound


def movement(rows: Sequence[dict[str, Any]], factors: dict[str, tuple] = FACTORS,
             paper: dict[str, float] = PAPER_TABLE2["change_pct"], parse=None) -> dict[str, dict[str, float]]:
    """Per figure of `paper` and factor: the largest |change - today's change| over the factor's
    consistent levels, in % of the paper's change (rows: today's and the one-factor ones;
    `parse` turns a row's reading back into its object, default reading_from_dict)."""
    parse = parse or reading_from_dict
    today = next(r for r in rows if r["id"] == "today")
    out: dict[str, dict[str, float]] = {k: {} for k in paper}
    for name in factors:
        mine = [r for r in rows if list(parse(r["reading"]).changed()) == [name] and r.get("consistent", True)]
        for k in paper:
            d = [abs(r["change_pct"][k] - today["change_pct"][k]) / abs(paper[k]) * 100.0
                 for r in mine if math.isfinite(r["change_pct"][k])]
            out[k][name] = max(d, default=0.0)
    return out


def pair_readings(move: dict[str, dict[str, float]], top: int = 2, factors: dict[str, tuple] = FACTORS,
                  base=None) -> tuple[list[list[str]], list]:
    """For each figure of `move` its `top` most moving factors as a pair; every combination of
    their non-default levels from `base` (default Reading()), deduplicated over the figures."""
    base = Reading() if base is None else base
    pairs: list[list[str]] = []
    for k in move:
        best = sorted(move[k], key=lambda f: -move[k][f])[:top]
        pr = sorted(best, key=list(factors).index)
        if pr not in pairs and len(pr) == 2 and all(move[k][f] > 0 for f in pr):
            pairs.append(pr)
    out: list = []
    for f1, f2 in pairs:
        for l1, l2 in itertools.product(factors[f1][1:], factors[f2][1:]):
            r = replace(base, **{f1: l1, f2: l2})
            if r not in out:
                out.append(r)
    return pairs, out


# ---------------------------------------------------------------- per figure, the answer

def reached_by(rows: Sequence[dict[str, Any]], key: str) -> list[str]:
    """The consistent readings that put `key` within the band with all four signs right."""
    return [r["id"] for r in rows if r["within_band"][key] and r["consistent"]]


def all_four(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The consistent readings that put all four figures within their bands at once."""
    return [r["id"] for r in rows if r["consistent"] and all(r["within_band"].values())]


def closest_row(rows: Sequence[dict[str, Any]], key: str) -> dict[str, Any]:
    """The consistent row that brings `key` nearest the paper, among those with all four signs
    right if any."""
    rows = [r for r in rows if r["consistent"]]
    pool = [r for r in rows if r["all_signs"]] or list(rows)
    return min(pool, key=lambda r: r["distance_pct"][key])


def optimise_figure(ex: Executor, row: dict[str, Any], key: str, *, popsize: int = 6, maxiter: int = 25,
                    seed: int = 1, progress=lambda _m: None) -> dict[str, Any]:
    """Over the calibration box of the row's reading: the admissible parameter set (four signs
    right, both damping ratios inside eq (30)'s 0.2..0.4) that brings `key`'s change nearest the
    paper. scipy's differential evolution, the whole population in one batch per generation,
    seeded with the row's calibrated values."""
    reading = reading_from_dict(row["reading"])
    params = [FIT_PARAMETERS[k] for k in fit_list(reading)]
    lo = np.array([p.lo for p in params])
    hi = np.array([p.hi for p in params])
    paper = PAPER_TABLE2["change_pct"]
    n_sims = [0]

    def objective(u: np.ndarray) -> np.ndarray:
        u = np.atleast_2d(u.T).T if u.ndim == 1 else u          # (n, S)
        pairs = [sets_from_fitted(reading, {p.key: float(lo[i] + u[i, s] * (hi[i] - lo[i]))
                                            for i, p in enumerate(params)}) for s in range(u.shape[1])]
        vals = table2_values(ex, reading, pairs, check=False)
        n_sims[0] += 2 * len(pairs)
        f = np.empty(len(vals))
        for s, v in enumerate(vals):
            ch = v["change_pct"]
            if not all(math.isfinite(ch[k]) for k in KEYS):
                f[s] = 1e3
                continue
            wrong = sum(1 for k in KEYS if np.sign(ch[k]) != np.sign(paper[k]))
            xi_pen = sum(max(0.0, XI_MIN - v[w]["xi"]) + max(0.0, v[w]["xi"] - XI_MAX) for w in ("before", "after"))
            f[s] = abs(ch[key] / paper[key] - 1.0) + 10.0 * wrong + xi_pen / XI_TOL
        return f

    x0 = np.array([(row["fitted"][p.key] - p.lo) / (p.hi - p.lo) for p in params])
    res, conv = evolve(objective, x0, popsize=popsize, maxiter=maxiter, seed=seed, label=key, progress=progress)
    best_fitted = {p.key: float(lo[i] + res.x[i] * (hi[i] - lo[i])) for i, p in enumerate(params)}
    vals = table2_values(ex, reading, [sets_from_fitted(reading, best_fitted)], check=False)[0]
    j = judge(vals["change_pct"])
    return {
        "reading": row["id"], "figure": key, "paper_change_pct": paper[key],
        "best_change_pct": vals["change_pct"][key], "best_distance_pct": j["distance_pct"][key],
        "change_pct": vals["change_pct"], "all_signs": j["all_signs"],
        "xi": {"before": vals["before"]["xi"], "after": vals["after"]["xi"]},
        "within_band": j["within_band"][key], "fitted": best_fitted,
        "box": {p.key: [p.lo, p.hi] for p in params},
        "objective": "|change / paper - 1| + 10 per wrong sign + xi outside 0.2..0.4 / 0.02",
        "convergence": {**conv, "n_sims": n_sims[0]},
    }


def evolve(objective, x0: np.ndarray, *, popsize: int, maxiter: int, seed: int, label: str,
           progress=lambda _m: None):
    """scipy's differential evolution over the unit box of len(x0) coordinates, vectorised (the
    objective takes (n, S) and returns (S,)), seeded with x0, without polishing: the result and
    its convergence record (the best objective after each generation in `history`)."""
    from scipy.optimize import differential_evolution

    history: list[float] = []

    def callback(xk, convergence=None):
        history.append(float(objective(np.asarray(xk)[:, None])[0]))
        progress(f"{label}: generation {len(history)}, best objective {history[-1]:.4f}")

    t0 = time.perf_counter()
    start = float(objective(x0[:, None])[0])
    res = differential_evolution(objective, [(0.0, 1.0)] * len(x0), popsize=popsize, maxiter=maxiter, seed=seed,
                                 x0=x0, polish=False, vectorized=True, updating="deferred", tol=1e-3,
                                 callback=callback)
    return res, {"optimiser": "scipy.optimize.differential_evolution", "popsize": popsize,
                 "population": popsize * len(x0), "maxiter": maxiter, "nit": int(res.nit), "nfev": int(res.nfev),
                 "success": bool(res.success), "message": str(res.message), "best_objective": float(res.fun),
                 "start_objective": start, "history": history, "elapsed_s": time.perf_counter() - t0}


BEST_KEYS = ("reading", "best_change_pct", "best_distance_pct", "change_pct", "all_signs", "xi", "within_band",
             "fitted", "convergence")


def feasibility(rows: Sequence[dict[str, Any]], optimised: dict[str, dict[str, Any]],
                under_today: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """Per figure: `reached_by` (consistent readings within the band, all four signs right) or,
    when none, the optimiser's `best` and its `box`; `under_today` is the optimiser's best under
    today's reading for a figure today's calibration leaves outside the band."""
    out: dict[str, Any] = {}
    for k in KEYS:
        by = reached_by(rows, k)
        near = closest_row(rows, k)
        entry: dict[str, Any] = {"paper_change_pct": PAPER_TABLE2["change_pct"][k],
                                 "closest_reading": near["id"], "closest_change_pct": near["change_pct"][k]}
        out[k] = answer_entry(entry, k, by, optimised, under_today)
    return out


def answer_entry(entry: dict[str, Any], k: str, by: list, optimised: dict[str, dict[str, Any]],
                 under_today: dict[str, dict[str, Any]] | None, best_keys=BEST_KEYS) -> dict[str, Any]:
    """A feasibility entry's answer for figure `k`: the readings that reach it, or the optimiser's
    best and its box; beside it the optimiser's best under today's reading where there is one
    (Table 2's and the bench test's feasibility alike)."""
    if by:
        entry["reached_by"] = by
    else:
        opt = optimised[k]
        entry["best"] = {kk: opt[kk] for kk in best_keys}
        entry["box"] = opt["box"]
    if under_today and k in under_today:
        entry["under_today"] = {**{kk: under_today[k][kk] for kk in best_keys}, "box": under_today[k]["box"]}
    return entry


# ---------------------------------------------------------------- the committed file

def load_search(path: Path = SEARCH_FILE, schema: str = SCHEMA, version: int = VERSION,
                what: str = "the Table 2 search results") -> dict[str, Any]:
    """A committed search file (this one's, or another search's with its schema and version)."""
    try:
        d = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read {what}: {exc}") from None
    if d.get("schema") != schema or d.get("version") != version:
        raise InputError(f"{path}: expected schema {schema!r} version {version}")
    return d


def readings_summary(d: dict[str, Any]) -> list[dict[str, Any]]:
    """table2.readings of `eha reproduce --json`: each searched reading with its four changes."""
    return [{"id": r["id"], "stage": r["stage"], "flags": r["flags"], "change_pct": r["change_pct"],
             "all_signs": r["all_signs"], "within_band": r["within_band"],
             "calibration_cost": r["calibration"]["cost"]} for r in d["rows"]]
