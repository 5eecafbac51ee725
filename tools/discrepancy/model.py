"""The model of the workflow: the columns of each candidate effect (plant_sim.effects), fitted
linearly given its shape parameters, which a grid plus a bounded Brent search finds."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import lsq_linear, minimize_scalar

from plant_sim import effects as fx
from tools.discrepancy.record import Record

CANDIDATES = fx.EFFECT_NAMES
MAX_EFFECTS = 2
#: held-out squared error must fall by this fraction: an effect worth naming explains more
#: than about half the noise floor's variance (and a gap shrink of 40 % needs far more)
MIN_CV_GAIN = 0.2
MIN_SEGMENT_SHARE = 0.5

# search ranges of the shape parameters (what a rig could plausibly show, with margin)
DELAY_RANGE_S = (0.0, 0.025)


GAP_RANGE_M = (0.0, 0.008)
DEAD_BAND_RANGE_M_S = (0.0, 0.08)
OIL_TAU_RANGE_S = (3e-4, 0.03)
#: beta = L sqrt(c / 1 kN), m^0.5 s^-0.5: L = 1 m/s (BenchEffects' limit) at c = 4 kN s/m is 2, and
#: the grid's lowest step, 0.01, is L = 8 mm/s at 1.5 kN s/m
LEAK_RANGE_M_S = (0.0, 2.0)


@dataclass(frozen=True)
class Shapes:
    delay_s: float = 0.0
    gap_m: float = 0.0
    dead_band_m_s: float = 0.0
    oil_tau_s: float = 0.0        # c / k of the oil column
    oil_quad_ratio: float = 0.0   # C2 / c inside the column (s/m)
    inherent_share: float = 1.0   # cs / (cs + ce) inside the column, with a rectifier drop
    leak_m_s: float = 0.0         # beta = L sqrt(c / 1 kN) of the bypass (m^0.5/s^0.5), see leak_motor_velocity
    leak_quad_ratio: float = 0.0  # C2 / c of the damping law behind the bypass (s/m)


SHAPE_OF = {"sensor_delay": ("delay_s",), "backlash": ("gap_m",),
            "rectifier_drop": ("dead_band_m_s",), "oil_compressibility": ("oil_tau_s", "oil_quad_ratio"),
            "leakage": ("leak_m_s", "leak_quad_ratio")}

#: pairs the model does not compose (plant_sim.effects.rod_force_record: a leak behind a soft column)
NOT_COMPOSED = (frozenset({"oil_compressibility", "leakage"}),)


def leak_law(effects, sh: Shapes) -> fx.DamperLaw:
    """The damping law behind the bypass scaled to c = 1 (the fit's column c_total scales it):
    g1(w) = w + r w|w| with r = C2 / c, and with a rectifier drop in the model too the inherent
    share and the dead band: g1(w) = share w + (1 - share) dz(w, v_d) + r w|w|."""
    rect = "rectifier_drop" in effects
    share = sh.inherent_share if rect else 1.0
    return fx.DamperLaw(share, 1.0 - share, sh.leak_quad_ratio, sh.dead_band_m_s if rect else 0.0)


def leak_motor_velocity(u: np.ndarray, law: fx.DamperLaw, beta: float) -> np.ndarray:
    """The motor velocity of a leaking path, w + L sqrt(c g1(w) / 1 kN) = u with the whole law
    c g1 (g1 = `law`, scaled to c = 1): plant_sim.effects.bypass_velocity on the unit law with
    the bypass beta sqrt(1 kN) (scaling the law by c and L by 1 / sqrt(c) leaves w alone), so
    the shape parameter beta = L sqrt(c / 1 kN) and the law's ratios fix w, and c stays a
    linear coefficient. physical() turns beta into L with the fitted c; the named model is the
    plant's, exactly."""
    return fx.bypass_velocity(u, law, beta * math.sqrt(fx.LEAKAGE_REFERENCE_N))


def composable(effects) -> bool:
    return not any(pair <= set(effects) for pair in NOT_COMPOSED)


def nominal_law(rec: Record) -> fx.DamperLaw:
    """The nominal fit's damping law (c, C2; what the bypass and the drift columns are built on)."""
    coef = rec.nominal_coef or {"c": 1.0, "C2": 0.0}
    return fx.DamperLaw(max(coef["c"], 1.0), 0.0, max(coef["C2"], 0.0))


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
    u = rec.cached(("play", gap), lambda: fx.backlash_record(rec.x_smooth, rec.v, gap)) if gap else rec.v
    leak = "leakage" in effects
    if leak:
        piston, law1 = u, leak_law(effects, sh)
        u = rec.cached(("leak", gap, sh.leak_m_s, law1), lambda: leak_motor_velocity(piston, law1, sh.leak_m_s))
    cols: list[tuple[str, np.ndarray, float, float]] = [("ks", rec.x_smooth, -inf, inf)]
    if "progressive_spring" in effects:
        cols.append(("k3", fx.progressive_spring_force(rec.x_smooth, 1.0), 0.0, inf))
    if "damping_drift" in effects:
        law0 = nominal_law(rec)
        w = u
        energy = rec.cached(("energy", gap) + ((sh.leak_m_s, law1) if leak else ()),
                            lambda: fx.dissipated_energy_record(rec.t, law0.force(w), rec.v) / 1000.0)
        cols.append(("drift", -energy * u, 0.0, inf))
    rect = "rectifier_drop" in effects
    if "oil_compressibility" in effects:
        share = sh.inherent_share if rect else 1.0
        law = fx.DamperLaw(share, 1.0 - share, sh.oil_quad_ratio, sh.dead_band_m_s if rect else 0.0)
        column = rec.cached(("oil", gap, sh.oil_tau_s, law),
                            lambda: fx.oil_column_record(rec.t, u, 1.0 / sh.oil_tau_s, law))
        cols.append(("c_total", column, 0.0, inf))
    elif leak:
        # the bypass acts on the whole law, so the law's shape is fixed by the shapes and the
        # fit scales it: one column, c_total g1(w)
        cols.append(("c_total", law1.force(u), 0.0, inf))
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
    return _evaluate_once(rec, effects, sh, n_shape)


def _evaluate_once(rec: Record, effects: tuple[str, ...], sh: Shapes, n_shape: int) -> Fit:
    names, mat, lo, hi = _columns(rec, effects, sh)
    coef = _solve(mat, rec.f, lo, hi)
    pred = mat @ coef
    rss = float(np.sum((rec.f - pred) ** 2))
    return Fit(tuple(effects), sh, names, dict(zip(names, map(float, coef))), rss, pred, mat, lo, hi, n_shape)


def _search(cost, lo: float, hi: float, n_grid: int, log: bool = False,
            screen_rss: float | None = None) -> float:
    """Grid, then bounded Brent between the best grid point's neighbours. Sizes span decades
    (a 1 ms delay and a 20 ms one are both real), so the grid is geometric (log) or 0 plus a
    geometric run from hi / 200 (linear ranges starting at 0). With `screen_rss` (the model
    without this effect), a grid that gains less than SCREEN_GAIN of it stops there: such a
    candidate cannot pass the held-out check, so refining it is wasted work."""
    if log:
        grid = np.geomspace(lo, hi, n_grid)
    else:
        grid = np.concatenate([[lo], np.geomspace(max(lo, hi / 200.0), hi, n_grid - 1)])
    vals = [cost(float(g)) for g in grid]
    k = int(np.argmin(vals))
    if screen_rss is not None and 1.0 - vals[k] / screen_rss < SCREEN_GAIN:
        return float(grid[k])
    return _refine(cost, float(grid[max(k - 1, 0)]), float(grid[min(k + 1, n_grid - 1)]), log,
                   float(grid[k]), vals[k], (hi - lo) * 1e-5)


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
        u = fx.backlash_record(rec.x_smooth, rec.v, sh.gap_m)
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
        if ("oil_compressibility" in effects or "leakage" in effects) and new in (
                "oil_compressibility", "leakage", "rectifier_drop"):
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
                return _evaluate(rec, effects, replace(sh, **{p: val}), n_shape).rss  # noqa: B023 (used in this round)
            screen = None if refine_all else base_rss
            if p == "delay_s":
                val = _search(cost, *DELAY_RANGE_S, 14, screen_rss=screen)
            elif p == "gap_m":
                val = _search(cost, *GAP_RANGE_M, 17, screen_rss=screen)
            elif p == "dead_band_m_s":
                val = _search(cost, *DEAD_BAND_RANGE_M_S, 17, screen_rss=screen)
            elif p == "leak_m_s":
                beta, ratio = _search_leak(rec, effects, sh, n_shape, nominal, screen)
                sh = replace(sh, leak_quad_ratio=ratio)
                val = beta
            elif p == "leak_quad_ratio":
                if not refine_all:  # found with beta
                    continue
                r0 = sh.leak_quad_ratio
                val = _refine(cost, 0.0, max(3.0 * r0, 0.5), False, r0, cost(r0), 1e-3 * max(r0, 0.1))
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
    if "rectifier_drop" in effects and "oil_compressibility" not in effects and "leakage" not in effects:
        cs, ce = fit.coef["cs"], fit.coef["ce"]
        if cs + ce > 0:
            fit.shapes = replace(fit.shapes, inherent_share=cs / (cs + ce))
    return fit


def _search_leak(rec: Record, effects: tuple[str, ...], sh: Shapes, n_shape: int, nominal: "Fit",
                 screen_rss: float | None) -> tuple[float, float]:
    """(beta, r) of the bypass: beta by _search, each trial with the law's ratio r = C2 / c that
    fits best at that beta (bounded Brent). A leak steals most of the flow at low velocity, which
    a nominal fit answers with a small c and a large C2, so the nominal ratio is a poor guess;
    the bracket reaches three times it (or 0.5 s/m)."""
    c0 = max(nominal.coef["c"], 1.0)
    r_hi = max(3.0 * max(nominal.coef["C2"], 0.0) / c0, 0.5)
    best_ratio: dict[float, float] = {}

    def rss(beta: float, ratio: float) -> float:
        return _evaluate(rec, effects, replace(sh, leak_m_s=beta, leak_quad_ratio=ratio), n_shape).rss

    def cost(beta: float) -> float:
        res = minimize_scalar(lambda r: rss(beta, float(r)), bounds=(0.0, r_hi), method="bounded",
                              options={"xatol": 1e-3 * r_hi})
        best_ratio[beta] = float(res.x)
        return float(res.fun)

    beta = _search(cost, *LEAK_RANGE_M_S, 17, screen_rss=screen_rss)
    if beta not in best_ratio:
        cost(beta)
    return beta, best_ratio[beta]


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
    resid = held_out_residuals(rec, fit)
    return np.array([float(np.sum(resid[s.start:s.stop] ** 2)) for s in rec.segments])


def held_out_residuals(rec: Record, fit: Fit) -> np.ndarray:
    """The residual of every sample predicted with its segment held out (held_out_rss)."""
    parts = [(fit.columns[s.start:s.stop], rec.f[s.start:s.stop]) for s in rec.segments]
    grams = [(m.T @ m, m.T @ y) for m, y in parts]
    g_all = sum(g for g, _ in grams)
    r_all = sum(r for _, r in grams)
    out = np.empty(rec.n)
    for s, (m, y), (g, r) in zip(rec.segments, parts, grams):
        coef = _solve_gram(g_all - g, r_all - r, fit.lower, fit.upper)
        out[s.start:s.stop] = y - m @ coef
    return out
