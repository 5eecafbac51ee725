"""`eha discrepancy CSV --json OUT` (also `python -m tools.discrepancy CSV --json OUT`): where
does the paper's EHA force model disagree with a measured force test, which physical effect
is missing, and how much better is the model with it.

1. Nominal fit, as the paper's section 3.2: F = ks x + c v + C2 v|v| by least squares (the
   lambda = 1 limit of `eha identify`'s RLS); c is inherent + electrical damping at the test's
   unknown load.
2. Where it disagrees: residual RMS against a noise floor (second differences), lag-1
   autocorrelation, binned residual against velocity, displacement (rising and falling: the
   loop) and acceleration, the residual's spectral peaks, and per segment its harmonics of
   the excitation (segments are found from the displacement's zero crossings).
3. Which effect: each candidate of CANDIDATES (plant_sim.effects.EFFECT_NAMES) is added to the
   current model and refitted: linear coefficients by bounded linear least squares (signs
   physical: friction, mass, damping >= 0), the one shape parameter of a nonlinear effect
   (delay, gap, dead band, oil-column time constant) by a grid plus bounded Brent search.
   A candidate is accepted when (a) the Bayesian information criterion drops, (b) with each
   segment held out in turn, the linear coefficients refitted on the rest predict the
   held-out segments with at least MIN_CV_GAIN less squared error, and (c) at least half the
   held-out segments improve. Of the accepted ones the lowest BIC wins; forward selection
   repeats up to MAX_EFFECTS, then each named effect must still pass given the others.
   A clean file (also a noisy one) passes nothing and gets an empty list.
4. The named effects are evaluated through plant_sim.effects.rod_force_record (the plant's
   own code) with the fitted sizes; the gap (NRMSE = RMS(measured - model) / std(measured))
   is reported before and after, overall and per segment, and a PNG of the force loops before
   and after is written beside the JSON as `<OUT without .json>.loops.png`.
5. The JSON has exactly the keys effects, gap_before, gap_after, nominal, segments.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.optimize import lsq_linear, minimize_scalar

from plant_sim import effects as fx
from plant_sim.errors import InputError
from plant_sim.fileio import atomic_path, write_json_atomic
from plant_sim.params import EffectsParams, ParamSet, load_params
from tools.forcetest import ForceTest, read_forcetest

CANDIDATES = fx.EFFECT_NAMES
MAX_EFFECTS = 2
#: held-out squared error must fall by this fraction: an effect worth naming explains more
#: than about half the noise floor's variance (and a gap shrink of 40 % needs far more)
MIN_CV_GAIN = 0.2
MIN_SEGMENT_SHARE = 0.5
MIN_SEGMENTS = 4

# search ranges of the shape parameters (what a rig could plausibly show, with margin)
DELAY_RANGE_S = (0.0, 0.025)
GAP_RANGE_M = (0.0, 0.008)
DEAD_BAND_RANGE_M_S = (0.0, 0.08)
OIL_TAU_RANGE_S = (3e-4, 0.03)


# --- data preparation -------------------------------------------------------------------------

@dataclass(frozen=True)
class Segment:
    index: int
    group: int          # which constant-frequency run it belongs to
    start: int
    stop: int
    frequency_hz: float
    amplitude_m: float


@dataclass
class Record:
    source: str
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    f: np.ndarray
    current: np.ndarray | None
    segments: list[Segment]
    params: ParamSet
    #: columns that cost a simulation (backlash play, oil column), keyed by their shape
    cache: dict = field(default_factory=dict)

    def cached(self, key: tuple, make):
        if key not in self.cache:
            if len(self.cache) > 64:
                self.cache.pop(next(iter(self.cache)))
            self.cache[key] = make()
        return self.cache[key]

    @property
    def n(self) -> int:
        return len(self.t)


def find_segments(t: np.ndarray, x: np.ndarray, min_segments: int = MIN_SEGMENTS) -> list[Segment]:
    """Constant-frequency runs of the imposed sine (from upward zero crossings with
    hysteresis), split by whole cycles until there are `min_segments` to hold out."""
    centre = float(np.median(x))
    xs = x - centre
    h = 0.05 * float(np.max(np.abs(xs)))
    crossings = []
    armed = False
    for i, val in enumerate(xs.tolist()):
        if val < -h:
            armed = True
        elif armed and val >= 0.0:
            crossings.append(i)
            armed = False
    n = len(t)
    # runs of cycles with one period: (start crossing idx, end crossing idx)
    runs: list[list[int]] = []
    if len(crossings) >= 2:
        periods = np.diff(t[crossings])
        run = [0]
        for j in range(1, len(periods)):
            ref = float(np.median(periods[run]))
            if abs(periods[j] / ref - 1.0) > 0.1:
                runs.append(run)
                run = []
            run.append(j)
        runs.append(run)
    pieces: list[tuple[int, int, int, float]] = []  # (start, stop, group, freq)
    if not runs:
        pieces = [(0, n, 0, 0.0)]
    else:
        for g, run in enumerate(runs):
            start = 0 if g == 0 else crossings[run[0]]
            stop = n if g == len(runs) - 1 else crossings[run[-1] + 1]
            freq = 1.0 / float(np.median(np.diff(t[crossings])[run]))
            pieces.append((start, stop, g, freq))
    # split the piece with most whole cycles (by a crossing near its middle) until enough
    while len(pieces) < min_segments:
        best, best_cycles = None, 1
        for k, (s, e, g, fr) in enumerate(pieces):
            inner = [c for c in crossings if s < c < e]
            if len(inner) > best_cycles:
                best, best_cycles = k, len(inner)
        if best is None:
            s, e, g, fr = max(pieces, key=lambda p: p[1] - p[0])
            k = pieces.index((s, e, g, fr))
            mid = (s + e) // 2
            if e - s < 2 * 50:
                break
        else:
            k = best
            s, e, g, fr = pieces[k]
            inner = [c for c in crossings if s < c < e]
            mid = inner[len(inner) // 2]
        pieces[k:k + 1] = [(s, mid, g, fr), (mid, e, g, fr)]
    segs = []
    for i, (s, e, g, fr) in enumerate(pieces):
        seg_x = x[s:e]
        segs.append(Segment(i, g, s, e, fr, 0.5 * float(seg_x.max() - seg_x.min())))
    return segs


def prepare(test: ForceTest, params: ParamSet) -> Record:
    v, a = test.kinematics()
    segs = find_segments(test.time_s, test.displacement_m)
    return Record(test.source, test.time_s, test.displacement_m, v, a, test.force_n, test.current_a,
                  segs, params)


# --- the model: columns from plant_sim.effects, fitted linearly given shape parameters --------

@dataclass(frozen=True)
class Shapes:
    delay_s: float = 0.0
    gap_m: float = 0.0
    dead_band_m_s: float = 0.0
    oil_tau_s: float = 0.0        # c / k of the oil column
    oil_quad_ratio: float = 0.0   # C2 / c inside the column (s/m)
    inherent_share: float = 1.0   # cs / (cs + ce) inside the column, with a rectifier drop


SHAPE_OF = {"sensor_delay": ("delay_s",), "backlash": ("gap_m",),
            "rectifier_drop": ("dead_band_m_s",), "oil_compressibility": ("oil_tau_s", "oil_quad_ratio")}


@dataclass
class Fit:
    effects: tuple[str, ...]
    shapes: Shapes
    names: list[str]
    coef: dict[str, float]
    rss: float
    pred: np.ndarray
    columns: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    n_shape: int
    refined: bool = False

    @property
    def n_params(self) -> int:
        return len(self.names) + self.n_shape

    def bic(self, n: int) -> float:
        return n * math.log(max(self.rss, 1e-300) / n) + self.n_params * math.log(n)


def _columns(rec: Record, effects: tuple[str, ...], sh: Shapes) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    inf = np.inf
    gap = sh.gap_m if "backlash" in effects else 0.0
    u = rec.cached(("play", gap), lambda: fx.backlash_record(rec.x, rec.v, gap)) if gap else rec.v
    cols: list[tuple[str, np.ndarray, float, float]] = [("ks", rec.x, -inf, inf)]
    rect = "rectifier_drop" in effects
    if "oil_compressibility" in effects:
        share = sh.inherent_share if rect else 1.0
        law = fx.DamperLaw(share, 1.0 - share, sh.oil_quad_ratio, sh.dead_band_m_s if rect else 0.0)
        column = rec.cached(("oil", gap, sh.oil_tau_s, law),
                            lambda: fx.oil_column_record(rec.t, u, 1.0 / sh.oil_tau_s, law))
        cols.append(("c_total", column, 0.0, inf))
    elif rect:
        cols.append(("cs", u, 0.0, inf))
        cols.append(("ce", fx.rectified_current(u, sh.dead_band_m_s, 1.0), 0.0, inf))
        cols.append(("C2", u * np.abs(u), 0.0, inf))
    else:
        cols.append(("c", u, 0.0, inf))
        cols.append(("C2", u * np.abs(u), 0.0, inf))
    if "coulomb_friction" in effects:
        cols.append(("friction_n", fx.coulomb_friction_force(rec.v, 1.0), 0.0, inf))
    if "rotor_inertia" in effects:
        cols.append(("mass_kg", fx.inertia_force(rec.a, 1.0), 0.0, inf))
    if "force_offset" in effects:
        cols.append(("offset_n", fx.force_offset(rec.x, 1.0), -inf, inf))
    names = [c[0] for c in cols]
    mat = np.column_stack([c[1] for c in cols])
    if "sensor_delay" in effects and sh.delay_s > 0:
        mat = np.column_stack([fx.delay_record(rec.t, mat[:, j], sh.delay_s) for j in range(mat.shape[1])])
    return names, mat, np.array([c[2] for c in cols]), np.array([c[3] for c in cols])


def _solve(mat: np.ndarray, y: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Bounded linear least squares min |mat c - y| with lower <= c <= upper."""
    return _solve_gram(mat.T @ mat, mat.T @ y, lower, upper)


def _solve_gram(gram: np.ndarray, rhs: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The same from the normal equations (a p x p problem however long the record). Columns
    are scaled to a unit diagonal first; the bounded case runs BVLS on the Cholesky factor,
    whose squared residual differs from the original one by a constant."""
    d = np.sqrt(np.diag(gram))
    d[d == 0] = 1.0
    g = gram / np.outer(d, d)
    r = rhs / d
    coef, *_ = np.linalg.lstsq(g, r, rcond=1e-12)
    if np.any(coef < lower * d - 1e-12) or np.any(coef > upper * d + 1e-12):
        chol = np.linalg.cholesky(g + 1e-12 * np.eye(len(g)))
        b = np.linalg.solve(chol, r)
        coef = lsq_linear(chol.T, b, bounds=(lower * d, upper * d), method="bvls").x
    return coef / d


def _evaluate(rec: Record, effects: tuple[str, ...], sh: Shapes, n_shape: int) -> Fit:
    names, mat, lo, hi = _columns(rec, effects, sh)
    coef = _solve(mat, rec.f, lo, hi)
    pred = mat @ coef
    rss = float(np.sum((rec.f - pred) ** 2))
    return Fit(tuple(effects), sh, names, dict(zip(names, map(float, coef))), rss, pred, mat, lo, hi, n_shape)


def _search(cost, lo: float, hi: float, n_grid: int, log: bool = False,
            screen_rss: float | None = None) -> float:
    """Grid, then bounded Brent between the best grid point's neighbours. With `screen_rss`
    (the model without this effect), a grid that gains less than SCREEN_GAIN of it stops
    there: such a candidate cannot pass the held-out check, so refining it is wasted work."""
    grid = np.geomspace(lo, hi, n_grid) if log else np.linspace(lo, hi, n_grid)
    vals = [cost(float(g)) for g in grid]
    k = int(np.argmin(vals))
    if screen_rss is not None and 1.0 - vals[k] / screen_rss < SCREEN_GAIN:
        return float(grid[k])
    return _refine(cost, float(grid[max(k - 1, 0)]), float(grid[min(k + 1, n_grid - 1)]), log,
                   float(grid[k]), vals[k], (hi - lo) * 1e-4)


def _refine(cost, a: float, b: float, log: bool, best: float, best_val: float, xatol: float) -> float:
    if log:
        res = minimize_scalar(lambda s: cost(float(math.exp(s))), bounds=(math.log(a), math.log(b)),
                              method="bounded", options={"xatol": 0.01})
        x = float(math.exp(res.x))
    else:
        res = minimize_scalar(lambda s: cost(float(s)), bounds=(a, b), method="bounded",
                              options={"xatol": xatol})
        x = float(res.x)
    return x if res.fun <= best_val else best


def _oil_linear(rec: Record, effects: tuple[str, ...], sh: Shapes, nominal: "Fit") -> tuple[float, float]:
    """First-order oil column, linear in 1/k: F_h ~ g(u) - g'(u)^2 du/dt / k with the nominal
    g. Gives a start for the time constant c / k and the in-sample RSS of that approximation,
    without simulating the column."""
    others = tuple(e for e in effects if e != "oil_compressibility")
    names, mat, lo, hi = _columns(rec, others, sh)
    c = max(nominal.coef["c"], 1.0)
    c2 = max(nominal.coef["C2"], 0.0)
    if "backlash" in effects:
        u = fx.backlash_record(rec.x, rec.v, sh.gap_m)
        du = np.gradient(u, rec.t)
    else:
        u, du = rec.v, rec.a
    phi = -((c + 2.0 * c2 * np.abs(u)) ** 2) * du
    if "sensor_delay" in effects and sh.delay_s > 0:
        phi = fx.delay_record(rec.t, phi, sh.delay_s)
    full = np.column_stack([mat, phi])
    coef = _solve(full, rec.f, np.append(lo, 0.0), np.append(hi, np.inf))
    rss = float(np.sum((rec.f - full @ coef) ** 2))
    return c * float(coef[-1]), rss


SCREEN_GAIN = 0.5 * MIN_CV_GAIN
#: accepted candidates within this factor of the best in-sample RSS are refined before choosing
RIVAL_RSS_MARGIN = 1.5


def fit_model(rec: Record, effects: tuple[str, ...], start: Shapes, nominal: "Fit",
              new: str | None = None, base_rss: float | None = None, refine_all: bool = False) -> Fit:
    """Fit a model with these effects. Only the new effect's shape parameters are searched
    (the others stay at `start`), unless refine_all: then every shape parameter, two rounds
    when there are several (the final model). `base_rss` enables the screen of _search."""
    effects = tuple(sorted(effects, key=CANDIDATES.index))
    sh = start
    if "oil_compressibility" in effects and sh.oil_tau_s == 0.0:
        c0 = max(nominal.coef["c"], 1.0)
        sh = replace(sh, oil_tau_s=2e-3, oil_quad_ratio=max(nominal.coef["C2"], 0.0) / c0)
    if "rectifier_drop" in effects:
        if rec.current is not None and sh.dead_band_m_s == 0.0:
            sh = replace(sh, dead_band_m_s=_dead_band_from_current(rec))
        if "oil_compressibility" in effects and new in ("oil_compressibility", "rectifier_drop"):
            sh = replace(sh, inherent_share=0.5 if sh.inherent_share == 1.0 else sh.inherent_share)
    searchable = [p for e in effects for p in SHAPE_OF.get(e, ())
                  if not (e == "rectifier_drop" and rec.current is not None)]
    n_shape = len(searchable) + (1 if "rectifier_drop" in effects and rec.current is not None else 0)
    if refine_all:
        params = searchable
        rounds = 2 if len(params) > 1 else 1
    else:
        params = [p for p in SHAPE_OF.get(new or "", ()) if p in searchable and p != "oil_quad_ratio"]
        rounds = 1
    for _ in range(rounds):
        for p in params:
            def cost(val: float, p: str = p) -> float:
                return _evaluate(rec, effects, replace(sh, **{p: val}), n_shape).rss
            screen = None if refine_all else base_rss
            if p == "delay_s":
                val = _search(cost, *DELAY_RANGE_S, 11, screen_rss=screen)
            elif p == "gap_m":
                val = _search(cost, *GAP_RANGE_M, 17, screen_rss=screen)
            elif p == "dead_band_m_s":
                val = _search(cost, *DEAD_BAND_RANGE_M_S, 17, screen_rss=screen)
            elif p == "oil_tau_s":
                lo, hi = OIL_TAU_RANGE_S
                if refine_all:
                    t0 = sh.oil_tau_s
                    val = _refine(cost, max(lo, t0 / 2), min(hi, t0 * 2), True, t0, cost(t0), 0.0)
                else:
                    t0, lin_rss = _oil_linear(rec, effects, sh, nominal)
                    t0 = min(max(t0, lo), hi)
                    if screen is not None and 1.0 - lin_rss / screen < SCREEN_GAIN:
                        val = t0
                    else:
                        val = _refine(cost, max(lo, t0 / 4), min(hi, t0 * 4), True, t0, cost(t0), 0.0)
            else:  # oil_quad_ratio, only when refining the final model
                r0 = sh.oil_quad_ratio
                val = _refine(cost, 0.0, max(3.0 * r0, 0.5), False, r0, cost(r0), 1e-3 * max(r0, 0.1))
            sh = replace(sh, **{p: val})
    fit = _evaluate(rec, effects, sh, n_shape)
    fit.refined = refine_all
    if "rectifier_drop" in effects and "oil_compressibility" not in effects:
        cs, ce = fit.coef["cs"], fit.coef["ce"]
        if cs + ce > 0:
            fit.shapes = replace(fit.shapes, inherent_share=cs / (cs + ce))
    return fit


def _dead_band_from_current(rec: Record) -> float:
    """The rectifier dead band seen directly in the logged current: I = g dz(v, v_d)."""
    cur = rec.current
    assert cur is not None
    def cost(vd: float) -> float:
        col = fx.rectified_current(rec.v, vd, 1.0)
        g = float(col @ cur / max(col @ col, 1e-30))
        return float(np.sum((cur - g * col) ** 2))
    return _search(cost, *DEAD_BAND_RANGE_M_S, 33)


def held_out_rss(rec: Record, fit: Fit) -> np.ndarray:
    """Squared error of each segment when the linear coefficients are refitted without it
    (the shape parameters stay as found on the whole record)."""
    parts = [(fit.columns[s.start:s.stop], rec.f[s.start:s.stop]) for s in rec.segments]
    grams = [(m.T @ m, m.T @ y) for m, y in parts]
    g_all = sum(g for g, _ in grams)
    r_all = sum(r for _, r in grams)
    out = np.empty(len(parts))
    for i, ((m, y), (g, r)) in enumerate(zip(parts, grams)):
        coef = _solve_gram(g_all - g, r_all - r, fit.lower, fit.upper)
        out[i] = float(np.sum((y - m @ coef) ** 2))
    return out


@dataclass
class Verdict:
    name: str
    fit: Fit
    bic_drop: float
    rss_reduction: float
    cv_reduction: float
    segments_improved: int
    segment_cv_gain: list[float]
    accepted: bool = False
    #: (rival name, its refined RSS / this one's) when near-equivalent candidates were refined
    rivals: list[tuple[str, float]] = field(default_factory=list)


def judge(rec: Record, base: Fit, base_cv: np.ndarray, cand: Fit, name: str) -> Verdict:
    cv = held_out_rss(rec, cand)
    gains = 1.0 - cv / np.maximum(base_cv, 1e-300)
    v = Verdict(name, cand, base.bic(rec.n) - cand.bic(rec.n), 1.0 - cand.rss / base.rss,
                1.0 - float(cv.sum() / base_cv.sum()), int(np.sum(cv < base_cv)),
                [float(g) for g in gains])
    v.accepted = (v.bic_drop > 0 and v.cv_reduction >= MIN_CV_GAIN
                  and v.segments_improved >= math.ceil(MIN_SEGMENT_SHARE * len(rec.segments)))
    return v


def select_effects(rec: Record, nominal: Fit, progress=lambda msg: None) -> tuple[Fit, list[Verdict], list[list[Verdict]]]:
    """Forward selection with the held-out check, then a backward check of each named effect."""
    current = nominal
    current_cv = held_out_rss(rec, nominal)
    chosen: list[Verdict] = []
    steps: list[list[Verdict]] = []
    while len(current.effects) < MAX_EFFECTS:
        verdicts = []
        for name in CANDIDATES:
            if name in current.effects:
                continue
            cand = fit_model(rec, current.effects + (name,), current.shapes, nominal, new=name,
                             base_rss=current.rss)
            verdicts.append(judge(rec, current, current_cv, cand, name))
            progress(f"  + {name}: rss -{verdicts[-1].rss_reduction:.1%}, held-out "
                     f"-{verdicts[-1].cv_reduction:.1%}, bic drop {verdicts[-1].bic_drop:.0f}")
        steps.append(verdicts)
        ok = [v for v in verdicts if v.accepted]
        if not ok:
            break
        # rivals that explain nearly the same (a late force channel and a soft oil column
        # both lag the damping force) are told apart only by their fully refined fits
        top = min(v.fit.rss for v in ok)
        rivals = [v for v in ok if v.fit.rss <= RIVAL_RSS_MARGIN * top]
        if len(rivals) > 1:
            for v in rivals:
                v.fit = fit_model(rec, v.fit.effects, v.fit.shapes, nominal, refine_all=True)
                v.bic_drop = current.bic(rec.n) - v.fit.bic(rec.n)
                v.rss_reduction = 1.0 - v.fit.rss / current.rss
            progress("  rivals refined: " + ", ".join(f"{v.name} rss {v.fit.rss:.6g}" for v in rivals))
        best = min(ok, key=lambda v: v.fit.bic(rec.n))
        if len(rivals) > 1:
            best.rivals = [(v.name, v.fit.rss / best.fit.rss) for v in rivals if v is not best]
        chosen.append(best)
        current = best.fit
        current_cv = held_out_rss(rec, current)
    # backward: with the others in, each named effect must still earn its place
    if len(current.effects) > 1:
        for name in list(current.effects):
            others = tuple(e for e in current.effects if e != name)
            reduced = _evaluate(rec, others, current.shapes, current.n_shape - len(
                [p for p in SHAPE_OF.get(name, ()) if not (name == "rectifier_drop" and rec.current is not None)])
                - (1 if name == "rectifier_drop" and rec.current is not None else 0))
            v = judge(rec, reduced, held_out_rss(rec, reduced), current, name)
            if not v.accepted:
                progress(f"  - {name}: no longer needed with {', '.join(others)}")
                current = reduced
                chosen = [c for c in chosen if c.name != name]
            else:
                for c in chosen:
                    if c.name == name:
                        c.bic_drop, c.rss_reduction, c.cv_reduction = v.bic_drop, v.rss_reduction, v.cv_reduction
                        c.segments_improved, c.segment_cv_gain = v.segments_improved, v.segment_cv_gain
    return current, chosen, steps


# --- from a fit to physical parameters and the plant's own force law -------------------------

def physical(rec: Record, fit: Fit, without: str | None = None
             ) -> tuple[float, fx.DamperLaw, EffectsParams, float]:
    """(ks, damper law, EffectsParams, reflected mass) of a fit, ready for rod_force_record;
    `without` switches one named effect off at its fitted other values (its contribution)."""
    c, sh = fit.coef, fit.shapes
    on = [e for e in fit.effects if e != without]
    rect = "rectifier_drop" in fit.effects
    dead_band = sh.dead_band_m_s if "rectifier_drop" in on else 0.0
    if "oil_compressibility" in fit.effects:
        ct = c["c_total"]
        share = sh.inherent_share if rect else 1.0
        law = fx.DamperLaw(ct * share, ct * (1 - share), ct * sh.oil_quad_ratio, dead_band)
        k_oil = ct / sh.oil_tau_s if "oil_compressibility" in on else 0.0
    elif rect:
        law = fx.DamperLaw(c["cs"], c["ce"], c["C2"], dead_band)
        k_oil = 0.0
    else:
        law = fx.DamperLaw(c["c"], 0.0, c["C2"])
        k_oil = 0.0
    p = rec.params
    drop_v = dead_band * fx.emf_per_velocity_v_s_per_m(p.eha, p.generator)
    eff = EffectsParams(coulomb_friction_n=c.get("friction_n", 0.0) if "coulomb_friction" in on else 0.0,
                        oil_compressibility_n_per_m=k_oil,
                        force_offset_n=c.get("offset_n", 0.0) if "force_offset" in on else 0.0,
                        backlash_m=sh.gap_m if "backlash" in on else 0.0,
                        rectifier_drop_v=drop_v,
                        sensor_delay_s=sh.delay_s if "sensor_delay" in on else 0.0)
    mass = c.get("mass_kg", 0.0) if "rotor_inertia" in on else 0.0
    return c["ks"], law, eff, mass


def plant_prediction(rec: Record, fit: Fit, without: str | None = None) -> np.ndarray:
    """The model's force through the plant's own code, plant_sim.effects.rod_force_record."""
    ks, law, eff, mass = physical(rec, fit, without)
    return fx.rod_force_record(rec.t, rec.x, rec.v, rec.a, spring_n_per_m=ks, damper=law,
                               effects=eff, reflected_mass_kg=mass)


def effect_parameters(rec: Record, fit: Fit, name: str) -> dict[str, float]:
    ks, law, eff, mass = physical(rec, fit)
    p = rec.params
    if name == "coulomb_friction":
        return {"friction_n": eff.coulomb_friction_n}
    if name == "rotor_inertia":
        per_j = p.eha.shaft_ratio_rad_per_m ** 2 * p.eha.volumetric_efficiency / p.eha.mechanical_efficiency
        return {"reflected_mass_kg": mass, "rotor_inertia_kg_m2": mass / per_j}
    if name == "oil_compressibility":
        return {"series_stiffness_n_per_m": eff.oil_compressibility_n_per_m,
                "time_constant_s": fit.shapes.oil_tau_s}
    if name == "force_offset":
        return {"offset_n": eff.force_offset_n}
    if name == "backlash":
        return {"gap_m": eff.backlash_m}
    if name == "rectifier_drop":
        out = {"drop_v": eff.rectifier_drop_v, "dead_band_m_s": law.dead_band_m_s,
               "inherent_damping_n_s_per_m": law.c_inherent_n_s_per_m,
               "electrical_damping_n_s_per_m": law.c_electric_n_s_per_m}
        if rec.current is not None:
            col = fx.rectified_current(rec.v, law.dead_band_m_s, 1.0)
            g = float(col @ rec.current / max(col @ col, 1e-30))
            if g > 0:
                out["loop_resistance_ohm"] = fx.emf_per_velocity_v_s_per_m(p.eha, p.generator) / g
        return out
    if name == "sensor_delay":
        return {"delay_s": eff.sensor_delay_s}
    raise ValueError(name)


# --- diagnostics ------------------------------------------------------------------------------

def nrmse(measured: np.ndarray, model: np.ndarray) -> float:
    sd = float(np.std(measured))
    return float(np.sqrt(np.mean((measured - model) ** 2)) / sd) if sd > 0 else float("nan")


def noise_floor(resid: np.ndarray) -> float:
    """White-noise RMS from second differences (smooth model error cancels in them)."""
    d2 = resid[2:] - 2 * resid[1:-1] + resid[:-2]
    return float(np.sqrt(np.mean(d2 ** 2) / 6.0))


def _binned(key: np.ndarray, resid: np.ndarray, bins: int = 12) -> tuple[list[float], list[float | None]]:
    edges = np.linspace(float(key.min()), float(key.max()), bins + 1)
    idx = np.clip(np.digitize(key, edges) - 1, 0, bins - 1)
    centres, means = [], []
    for b in range(bins):
        sel = idx == b
        centres.append(float(0.5 * (edges[b] + edges[b + 1])))
        means.append(float(resid[sel].mean()) if sel.sum() >= 5 else None)
    return centres, means


def residual_diagnostics(rec: Record, resid: np.ndarray) -> dict:
    rms = float(np.sqrt(np.mean(resid ** 2)))
    floor = noise_floor(resid)
    r0 = resid - resid.mean()
    lag1 = float(np.sum(r0[1:] * r0[:-1]) / max(np.sum(r0 * r0), 1e-300))
    vc, vm = _binned(rec.v, resid)
    ac, am = _binned(rec.a, resid)
    rising = rec.v > 0
    xc, xr = _binned(rec.x[rising], resid[rising]) if rising.sum() > 20 else ([], [])
    xcf, xf = _binned(rec.x[~rising], resid[~rising]) if (~rising).sum() > 20 else ([], [])
    dt = float(np.mean(np.diff(rec.t)))
    spec = np.abs(np.fft.rfft(resid)) * 2.0 / len(resid)
    freqs = np.fft.rfftfreq(len(resid), dt)
    order = np.argsort(spec[1:])[::-1][:6] + 1
    return {
        "rms_n": rms,
        "noise_floor_n": floor,
        "structured_fraction": max(0.0, 1.0 - floor ** 2 / rms ** 2) if rms > 0 else 0.0,
        "mean_n": float(resid.mean()),
        "lag1_autocorrelation": lag1,
        "vs_velocity": {"bin_centres_m_s": vc, "mean_n": vm},
        "vs_acceleration": {"bin_centres_m_s2": ac, "mean_n": am},
        "vs_displacement_loop": {"rising": {"bin_centres_m": xc, "mean_n": xr},
                                 "falling": {"bin_centres_m": xcf, "mean_n": xf}},
        "spectrum_peaks": [{"frequency_hz": float(freqs[k]), "amplitude_n": float(spec[k])} for k in order],
    }


def segment_harmonics(rec: Record, s: Segment, resid: np.ndarray, n_harm: int = 5) -> list[float]:
    """Amplitude (N) of the residual's mean and its first harmonics of the segment frequency."""
    if s.frequency_hz <= 0:
        return [float(resid[s.start:s.stop].mean())]
    tt = rec.t[s.start:s.stop]
    w = 2 * np.pi * s.frequency_hz
    cols = [np.ones_like(tt)]
    for k in range(1, n_harm + 1):
        cols += [np.sin(k * w * tt), np.cos(k * w * tt)]
    coef, *_ = np.linalg.lstsq(np.column_stack(cols), resid[s.start:s.stop], rcond=None)
    return [float(coef[0])] + [float(math.hypot(coef[2 * k - 1], coef[2 * k])) for k in range(1, n_harm + 1)]


def signature(rec: Record, name: str, resid: np.ndarray) -> dict[str, float]:
    """What in the nominal residual points at this effect (cheap, physically worded)."""
    vmax = float(np.max(np.abs(rec.v)))
    slow = np.abs(rec.v) < vmax / 3
    if name in ("coulomb_friction", "rectifier_drop"):
        up, down = slow & (rec.v > 0), slow & (rec.v < 0)
        out = {"residual_step_across_v0_n": float(resid[up].mean() - resid[down].mean()) if up.any() and down.any() else 0.0}
        if name == "rectifier_drop" and rec.current is not None:
            out["current_dead_band_m_s"] = _dead_band_from_current(rec)
        return out
    if name == "rotor_inertia":
        ks_seg, w2 = [], []
        for s in rec.segments:
            sl = slice(s.start, s.stop)
            if s.frequency_hz <= 0:
                continue
            m = np.column_stack([rec.x[sl], rec.v[sl], rec.v[sl] * np.abs(rec.v[sl])])
            ks_seg.append(float(np.linalg.lstsq(m, rec.f[sl], rcond=None)[0][0]))
            w2.append((2 * np.pi * s.frequency_hz) ** 2)
        slope = float(np.polyfit(w2, ks_seg, 1)[0]) if len(set(np.round(w2, 3))) > 1 else 0.0
        return {"apparent_stiffness_vs_omega2_slope_kg": slope}
    if name == "force_offset":
        return {"residual_mean_n": float(resid.mean())}
    if name in ("sensor_delay", "oil_compressibility"):
        return {"residual_correlation_with_acceleration": float(np.corrcoef(resid, rec.a)[0, 1])}
    if name == "backlash":
        return {"residual_mean_while_slow_n": float(np.mean(resid[slow] * np.sign(rec.v[slow])))}
    return {}


def nominal_ci(rec: Record, fit: Fit) -> dict[str, list[float]]:
    mat = fit.columns
    resid = rec.f - fit.pred
    sigma2 = float(resid @ resid / max(rec.n - mat.shape[1], 1))
    cov = sigma2 * np.linalg.pinv(mat.T @ mat)
    std = np.sqrt(np.diag(cov))
    names = {"ks": "ks_n_per_m", "c": "c_n_s_per_m", "C2": "c2_n_s2_per_m2"}
    return {names[n]: [fit.coef[n] - 1.96 * std[i], fit.coef[n] + 1.96 * std[i]] for i, n in enumerate(fit.names)}


# --- the workflow -----------------------------------------------------------------------------

@dataclass
class Result:
    report: dict
    rec: Record
    nominal: Fit
    final: Fit
    pred_before: np.ndarray
    pred_after: np.ndarray
    lines: list[str] = field(default_factory=list)


def analyse(test: ForceTest, params: ParamSet, progress=lambda msg: None) -> Result:
    rec = prepare(test, params)
    if len(rec.segments) < 2:
        raise InputError(f"{test.source}: too short to hold out segments ({rec.n} samples); "
                         "expected several cycles of the imposed sine")
    nominal = _evaluate(rec, (), Shapes(), 0)
    resid0 = rec.f - nominal.pred
    final, chosen, steps = select_effects(rec, nominal, progress)
    if any(e in SHAPE_OF for e in final.effects) and not final.refined:
        final = fit_model(rec, final.effects, final.shapes, nominal, refine_all=True)
    pred_after = plant_prediction(rec, final) if final.effects else nominal.pred
    gap_before, gap_after = nrmse(rec.f, nominal.pred), nrmse(rec.f, pred_after)
    effects_out = []
    for v in sorted(chosen, key=lambda c: CANDIDATES.index(c.name)):
        step = next((st for st in steps if any(x is v for x in st)), [])
        contribution = pred_after - plant_prediction(rec, final, without=v.name)
        effects_out.append({
            "name": v.name,
            "parameters": effect_parameters(rec, final, v.name),
            "evidence": {
                "bic_drop": v.bic_drop,
                "rss_reduction": v.rss_reduction,
                "held_out_rss_reduction": v.cv_reduction,
                "segments_improved": v.segments_improved,
                "segments_total": len(rec.segments),
                "held_out_gain_per_segment": v.segment_cv_gain,
                "contribution_rms_n": float(np.sqrt(np.mean(contribution ** 2))),
                "signature": signature(rec, v.name, resid0),
                # a rival near 1.0 means the data barely tell the two apart (a short sensor
                # delay and a stiff oil column both lag the damping force)
                "refined_rivals_rss_ratio": {name: ratio for name, ratio in v.rivals},
                "runners_up": [{"name": x.name, "held_out_rss_reduction": x.cv_reduction, "bic_drop": x.bic_drop}
                               for x in sorted(step, key=lambda x: -x.cv_reduction) if x is not v][:3],
            },
        })
    resid1 = rec.f - pred_after
    segments_out = []
    for s in rec.segments:
        sl = slice(s.start, s.stop)
        segments_out.append({
            "index": s.index, "group": s.group,
            "start_s": float(rec.t[s.start]), "end_s": float(rec.t[s.stop - 1]),
            "samples": s.stop - s.start,
            "frequency_hz": s.frequency_hz, "amplitude_m": s.amplitude_m,
            "peak_velocity_m_s": float(np.max(np.abs(rec.v[sl]))),
            "gap_before": nrmse(rec.f[sl], nominal.pred[sl]),
            "gap_after": nrmse(rec.f[sl], pred_after[sl]),
            "rms_residual_before_n": float(np.sqrt(np.mean(resid0[sl] ** 2))),
            "rms_residual_after_n": float(np.sqrt(np.mean(resid1[sl] ** 2))),
            "residual_harmonics_before_n": segment_harmonics(rec, s, resid0),
            "residual_harmonics_after_n": segment_harmonics(rec, s, resid1),
        })
    ks, law, _, _ = physical(rec, final)
    nominal_out = {
        "model": "F = ks x + c v + C2 v|v|",
        "parameters": {"ks_n_per_m": nominal.coef["ks"], "c_n_s_per_m": nominal.coef["c"],
                       "c2_n_s2_per_m2": nominal.coef["C2"]},
        "ci95": nominal_ci(rec, nominal),
        "refit_with_effects": {"ks_n_per_m": ks,
                               "c_n_s_per_m": law.c_inherent_n_s_per_m + law.c_electric_n_s_per_m,
                               "c2_n_s2_per_m2": law.c_quad_n_s2_per_m2},
        "samples": rec.n,
        "sample_rate_hz": float((rec.n - 1) / (rec.t[-1] - rec.t[0])),
        "residual": residual_diagnostics(rec, resid0),
        "residual_after": residual_diagnostics(rec, resid1),
        "selection": {"criterion": "BIC drop > 0, held-out RSS reduction >= %.2f, >= %.0f %% of held-out "
                                   "segments improved" % (MIN_CV_GAIN, 100 * MIN_SEGMENT_SHARE),
                      "steps": [[{"name": x.name, "bic_drop": x.bic_drop, "held_out_rss_reduction": x.cv_reduction,
                                  "segments_improved": x.segments_improved, "accepted": x.accepted}
                                 for x in step] for step in steps]},
    }
    report = _finite({"effects": effects_out, "gap_before": gap_before, "gap_after": gap_after,
                      "nominal": nominal_out, "segments": segments_out})
    return Result(report, rec, nominal, final, nominal.pred, pred_after)


def _finite(obj):
    """JSON has no NaN: a statistic that does not exist (a flat segment) becomes null."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_loops_png(path: Path, res: Result) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = res.rec
    groups: dict[int, list[Segment]] = {}
    for s in rec.segments:
        groups.setdefault(s.group, []).append(s)
    keys = sorted(groups)[:6]
    fig, axes = plt.subplots(2, len(keys), figsize=(4.2 * len(keys), 7.5), squeeze=False)
    names = ", ".join(e["name"] for e in res.report["effects"]) or "none named"
    for j, g in enumerate(keys):
        s0, s1 = groups[g][0].start, groups[g][-1].stop
        sl = slice(s0, s1)
        for row, (key, label) in enumerate(((rec.x, "displacement (mm)"), (rec.v, "velocity (m/s)"))):
            ax = axes[row][j]
            k = key[sl] * (1e3 if row == 0 else 1.0)
            ax.plot(k, rec.f[sl], ".", ms=1.2, color="0.6", label="measured")
            ax.plot(k, res.pred_before[sl], "-", lw=0.8, color="tab:blue", label="nominal")
            ax.plot(k, res.pred_after[sl], "-", lw=0.8, color="tab:red", label=f"with {names}")
            ax.set_xlabel(label)
            ax.set_ylabel("force (N)")
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(f"{groups[g][0].frequency_hz:.2f} Hz, gap {nrmse(rec.f[sl], res.pred_before[sl]):.3f}"
                             f" -> {nrmse(rec.f[sl], res.pred_after[sl]):.3f}")
    axes[0][0].legend(loc="upper left", fontsize=7)
    fig.suptitle(f"{Path(rec.source).name}: force loops before / after ({names})")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)


def png_path_for(json_out: Path) -> Path:
    name = json_out.name[:-5] if json_out.name.endswith(".json") else json_out.name
    return json_out.with_name(name + ".loops.png")


def report_lines(res: Result, png: Path | None) -> list[str]:
    r = res.report
    n = r["nominal"]["parameters"]
    lines = [f"discrepancy analysis of {res.rec.source}: {res.rec.n} samples, {len(res.rec.segments)} segments",
             f"  nominal fit: ks {n['ks_n_per_m']:.6g} N/m, c {n['c_n_s_per_m']:.6g} N s/m, "
             f"C2 {n['c2_n_s2_per_m2']:.6g} N s^2/m^2",
             f"  nominal residual: RMS {r['nominal']['residual']['rms_n']:.3g} N, noise floor "
             f"{r['nominal']['residual']['noise_floor_n']:.3g} N, lag-1 autocorrelation "
             f"{r['nominal']['residual']['lag1_autocorrelation']:.2f}",
             "  segment  f (Hz)  ampl (mm)  gap before  gap after"]
    for s in r["segments"]:
        lines.append(f"  {s['index']:7d} {s['frequency_hz']:7.2f} {1e3 * s['amplitude_m']:10.1f} "
                     f"{s['gap_before']:11.4f} {s['gap_after']:10.4f}")
    if not r["effects"]:
        lines.append("  named effects: none (no candidate passes the held-out check: the nominal model suffices)")
    for e in r["effects"]:
        ps = ", ".join(f"{k} {v:.4g}" for k, v in e["parameters"].items())
        ev = e["evidence"]
        lines.append(f"  named effect: {e['name']} ({ps}); held-out error -{ev['held_out_rss_reduction']:.1%}, "
                     f"{ev['segments_improved']}/{ev['segments_total']} segments better, BIC drop {ev['bic_drop']:.0f}")
    lines.append(f"  gap (NRMSE) before {r['gap_before']:.4f} -> after {r['gap_after']:.4f}")
    if png is not None:
        lines.append(f"  force loops before/after: {png}")
    return lines


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("csv", help="force-test file (tools/forcetest.py format)")
    parser.add_argument("--json", metavar="OUT", required=True, help="write the result JSON here "
                        "(the loop plot goes beside it as OUT-stem.loops.png)")
    parser.add_argument("--params", default="paper_table1",
                        help="parameter set for the machine constants (EMF and force per amp, shaft "
                             "ratio) that turn fitted shapes into volts and kg m^2 (default paper_table1)")
    parser.add_argument("--no-png", action="store_true", help="skip the loop plot")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def run(args: argparse.Namespace) -> int:
    params = load_params(args.params)
    test = read_forcetest(args.csv)
    progress = (lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    res = analyse(test, params, progress)
    out = Path(args.json)
    png = None if args.no_png else png_path_for(out)
    if png is not None:
        write_loops_png(png, res)
    write_json_atomic(out, res.report)
    for line in report_lines(res, png):
        print(line)
    print(f"  written {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m tools.discrepancy CSV --json OUT`: the same parser and code as `eha discrepancy`."""
    parser = argparse.ArgumentParser(prog="python -m tools.discrepancy", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except InputError as exc:
        print(f"eha discrepancy: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
