"""`eha calibrate`: fit the values the paper does not print (docs/physics.md#baseline-parameters: ms, mu, the
tyre stiffness, the R range, the pipeline loss, the "before optimisation" A, q, ke) to its
Table 2 and bench test, by bounded least squares (scipy.optimize.least_squares, trust-region
reflective), and write the calibrated "after" (Table 1) and "before" parameter sets with
their provenance.

Residuals are each target's error divided by its tolerance (docs/physics.md#reproduction-targets): Table 2's
eight absolute values (25 %), its four relative changes and the bench test's two (30 % of the
paper's change), plus hinge terms that keep both sets' damping ratio inside eq (30)'s
0.2..0.4. So |r| <= 1 means "that target met" and the cost says how far from all of them.

Not every target can be met at once, and the fit must be told which to give up. Table 2's
eta and sigma_Preg together pin the suspension velocity: eta = sum P_reg / sum cs v^2 with
cs = 500 N s/m and P_reg ~ v^2 (RMS/mean of about sqrt(3) to 2 for a Gaussian-like v) give
v_rms ~ 0.6 m/s, twice what a quarter car with Table 2's sigma_a shows (~0.3 m/s). So by
default the two absolute eta levels weigh a tenth (`--eta-level-weight 0.1`): the fit favours
sigma_Preg (the GA's objective) and the eta *change*, and reports how far the eta levels are.
Read as the regenerated energy over the passive suspension's whole damper
(docs/table2.md#answer), eta's levels come within reach.
Reported residuals are always the unweighted error / tolerance.

The fit works in coordinates normalised to the bounds; its Jacobian is a forward difference
computed in ONE batch per road (every perturbed before/after pair together), which is what the
batch simulator is for. Table 1's A, q, ke and the identified ks, cs are never fitted."""

from __future__ import annotations

import datetime as _dt
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.optimize import least_squares

from eha_common.errors import InputError
from plant_sim.params import ParamSet
from tools.executor import Evaluation, Executor, RoadSpec
from tools.paper.published import ABS_TOLERANCE_PCT, BENCH_KEYS, CHANGE_TOLERANCE_PCT, KEYS, PAPER_BENCH, PAPER_TABLE2


@dataclass(frozen=True)
class FitParameter:
    """One undocumented value: where it lives, whether it is shared by both sets or belongs to
    the "before" set only, and its physical bounds."""
    key: str
    section: str
    field: str
    scope: str  # "both" or "before"
    lo: float
    hi: float
    why: str


# Bounds keep every value physical for a mid-size passenger car quarter and this EHA class.
FIT_PARAMETERS: dict[str, FitParameter] = {p.key: p for p in (
    FitParameter("ms", "quarter_car", "sprung_mass_kg", "both", 200.0, 500.0, "quarter of a 0.9-2 t car"),
    FitParameter("mu", "quarter_car", "unsprung_mass_kg", "both", 25.0, 70.0, "wheel, hub, brake, half the link"),
    FitParameter("kt", "quarter_car", "tyre_stiffness_n_per_m", "both", 1.2e5, 3.5e5, "radial tyre stiffness"),
    FitParameter("r_max", "generator", "digipot_max_ohm", "both", 10.0, 200.0, "digital potentiometer range"),
    FitParameter("r_min", "generator", "digipot_wiper_ohm", "both", 0.05, 5.0, "digipot wiper (code 0)"),
    FitParameter("r_passive", "generator", "passive_resistance_ohm", "both", 0.5, 10.0,
                 "fixed load (passive policy; also the R of eq (30)'s xi)"),
    FitParameter("r_winding", "generator", "winding_resistance_ohm", "both", 0.3, 5.0, "generator winding"),
    FitParameter("r0", "generator", "regen_circuit_resistance_ohm", "both", 0.5, 20.0, "regen-circuit equivalent load"),
    FitParameter("pipe_d", "eha", "pipe_diameter_m", "both", 5.0e-3, 15.0e-3, "pipeline bore (C2 ~ 1/d^4)"),
    FitParameter("zeta", "eha", "local_loss_coefficient", "both", 0.0, 20.0, "pipeline local losses (C2)"),
    FitParameter("rotor_j", "eha", "rotor_inertia_kg_m2", "both", 0.0, 8.0e-5, "rotor + coupling inertia"),
    FitParameter("rotor_j_before", "eha", "rotor_inertia_kg_m2", "before", 0.0, 8.0e-5,
                 "the earlier prototype's generator (Figure 4) is another machine"),
    FitParameter("a_before", "eha", "piston_area_m2", "before", 5.0e-4, 1.5e-3,
                 "before-optimisation piston (25-44 mm bore)"),
    FitParameter("q_before", "eha", "motor_displacement_ml_per_rev", "before", 2.0, 8.0, "before-optimisation motor"),
    FitParameter("ke_before", "generator", "ke_v_min_per_rev", "before", 3.0e-3, 1.2e-2,
                 "before-optimisation generator"),
)}
# r_passive is left out by default: with the switching policies it only sets the R at which
# eq (30)'s xi is evaluated, so fitting it would just move xi into range by definition.
# zeta is left out because pipe_d already scales the same C2.
DEFAULT_FIT = ("ms", "mu", "kt", "r_max", "r_min", "r_winding", "r0", "pipe_d", "rotor_j",
               "rotor_j_before", "a_before", "q_before", "ke_before")
XI_MIN, XI_MAX, XI_TOL = 0.2, 0.4, 0.02
DIVERGED_RESIDUAL = 100.0


def residual_weights(eta_level_weight: float) -> np.ndarray:
    """Least-squares weight of each residual (module docstring); only the eta levels differ."""
    if not (np.isfinite(eta_level_weight) and eta_level_weight > 0):
        raise InputError(f"--eta-level-weight {eta_level_weight}: expected a number > 0")
    return np.array([eta_level_weight if n in ("table2.before.eta", "table2.after.eta") else 1.0
                     for n in residual_names()])


def residual_names() -> list[str]:
    names = [f"table2.{w}.{k}" for w in ("before", "after") for k in KEYS]
    names += [f"table2.change.{k}" for k in KEYS]
    names += [f"bench.change.{k}" for k in BENCH_KEYS]
    names += ["xi.before.low", "xi.before.high", "xi.after.low", "xi.after.high"]
    return names


def residuals_from_metrics(t2: dict[str, np.ndarray], bench: dict[str, np.ndarray], i_before: int,
                           i_after: int) -> np.ndarray:
    """The normalised residual vector of one before/after pair (see the module docstring)."""
    r = []
    vals = {}
    for w, i in (("before", i_before), ("after", i_after)):
        vals[w] = {k: float(t2[k][i]) * (100.0 if k == "eta" else 1.0) for k in KEYS}
        for k in KEYS:
            r.append((vals[w][k] / PAPER_TABLE2[w][k] - 1.0) * 100.0 / ABS_TOLERANCE_PCT)
    for k in KEYS:
        ours = 100.0 * (vals["after"][k] / vals["before"][k] - 1.0)
        paper = PAPER_TABLE2["change_pct"][k]
        r.append((ours - paper) / abs(paper) * 100.0 / CHANGE_TOLERANCE_PCT)
    for k in BENCH_KEYS:
        ours = 100.0 * (float(bench[k][i_after]) / float(bench[k][i_before]) - 1.0)
        paper = PAPER_BENCH["change_pct"][k]
        r.append((ours - paper) / abs(paper) * 100.0 / CHANGE_TOLERANCE_PCT)
    for i in (i_before, i_after):
        xi = float(t2["xi"][i])
        r.append(max(0.0, XI_MIN - xi) / XI_TOL)
        r.append(max(0.0, xi - XI_MAX) / XI_TOL)
    return np.array(r)


class Calibration:
    """The least-squares problem: normalised coordinates u in [0, 1]^n <-> physical values."""

    def __init__(self, before_base: ParamSet, after_base: ParamSet, fit: Sequence[str], executor: Executor,
                 policy: str, t2_road: RoadSpec, b_road: RoadSpec, *, fd_step: float = 0.01,
                 eta_level_weight: float = 0.1, eta_definition: str = "eq22", progress=lambda _m: None) -> None:
        unknown = [k for k in fit if k not in FIT_PARAMETERS]
        if unknown or not fit:
            raise InputError(f"--fit {','.join(fit)}: unknown parameter(s) {', '.join(unknown) or '(none given)'}; "
                             f"expected a comma list of {', '.join(FIT_PARAMETERS)}")
        if len(set(fit)) != len(fit):
            raise InputError(f"--fit {','.join(fit)}: a parameter is named twice")
        from plant_sim.metrics import ETA_READINGS

        if eta_definition not in ETA_READINGS:
            raise InputError(f"eta definition {eta_definition!r}: expected one of {', '.join(ETA_READINGS)}")
        # the Table 2 eta the residuals compare: eq (22) as printed, or another reading of it
        # (plant_sim.metrics.ETA_READINGS, docs/table2.md#readings)
        self.eta_key = f"eta.{eta_definition}"
        self.params = [FIT_PARAMETERS[k] for k in fit]
        self.before_base, self.after_base = before_base, after_base
        self.ex, self.policy = executor, policy
        self.t2_ev = Evaluation(road=t2_road, policy=policy, dt_s=t2_road.dt_s)
        self.b_ev = Evaluation(road=b_road, policy=policy, dt_s=b_road.dt_s)
        self.fd_step = fd_step
        self.weights = residual_weights(eta_level_weight)
        self.progress = progress
        self.lo = np.array([p.lo for p in self.params])
        self.hi = np.array([p.hi for p in self.params])
        self.n_fun = 0
        self.n_jac = 0
        self._last: tuple[np.ndarray, np.ndarray] | None = None
        self.n_sims = 0

    def initial_u(self) -> np.ndarray:
        """Where the baseline sets (docs/physics.md#baseline-parameters) sit in normalised coordinates."""
        u = []
        for p in self.params:
            base = self.before_base if p.scope == "before" else self.after_base
            v = getattr(getattr(base, p.section), p.field)
            if not p.lo <= v <= p.hi:
                raise InputError(f"{base.source}: [{p.section}].{p.field} = {v}: outside the calibration bounds "
                                 f"{p.lo:g}..{p.hi:g} of '{p.key}'")
            u.append((v - p.lo) / (p.hi - p.lo))
        return np.array(u)

    def physical(self, u: np.ndarray) -> dict[str, float]:
        return {p.key: float(self.lo[i] + u[i] * (self.hi[i] - self.lo[i])) for i, p in enumerate(self.params)}

    def sets(self, u: np.ndarray) -> tuple[ParamSet, ParamSet]:
        """(before, after) for one coordinate vector: shared values go into both sets."""
        vals = self.physical(u)
        upd_both: dict[str, dict[str, float]] = {}
        upd_before: dict[str, dict[str, float]] = {}
        for p in self.params:
            target = upd_before if p.scope == "before" else upd_both
            target.setdefault(p.section, {})[p.field] = vals[p.key]
        after = self.after_base.with_values(**upd_both)
        before = self.before_base.with_values(**{s: {**upd_both.get(s, {}), **upd_before.get(s, {})}
                                                 for s in set(upd_both) | set(upd_before)})
        return before, after

    def _evaluate(self, flat: list[ParamSet]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Table 2's and the bench test's metrics of the sets (a bench reading other than
        today's measures the bench on its rig: tools.paper.bench_test.BenchCalibration)."""
        t2, bench = self.ex.evaluate_many(flat, [self.t2_ev, self.b_ev])
        return t2, bench

    def _simulate(self, pairs: list[tuple[ParamSet, ParamSet]]) -> np.ndarray:
        flat = [ps for pair in pairs for ps in pair]
        t2, bench = self._evaluate(flat)
        t2 = {**t2, "eta": t2[self.eta_key]}
        self.n_sims += 2 * len(flat)
        r = np.array([residuals_from_metrics(t2, bench, 2 * j, 2 * j + 1) for j in range(len(pairs))])
        # a diverged set (NaN metrics) counts as 100 tolerances off on every target: far, but finite
        return np.where(np.isfinite(r), r, DIVERGED_RESIDUAL) * self.weights

    def fun(self, u: np.ndarray) -> np.ndarray:
        if self._last is not None and np.array_equal(self._last[0], u):
            return self._last[1].copy()  # least_squares starts where the baseline was already simulated
        self.n_fun += 1
        r = self._simulate([self.sets(u)])[0]
        self._last = (u.copy(), r.copy())
        self.progress(f"eval {self.n_fun}: cost {0.5 * float(r @ r):.4f}  " +
                      " ".join(f"{k}={v:.4g}" for k, v in self.physical(u).items()))
        return r

    def jac(self, u: np.ndarray) -> np.ndarray:
        """Forward differences, stepping inward at an upper bound; one batch for all columns."""
        self.n_jac += 1
        steps = np.where(u + self.fd_step <= 1.0, self.fd_step, -self.fd_step)
        points = [u] + [u + steps[j] * np.eye(len(u))[j] for j in range(len(u))]
        r = self._simulate([self.sets(p) for p in points])
        self.progress(f"jacobian {self.n_jac}: {len(points)} points in one batch per road")
        return ((r[1:] - r[0]) / steps[:, None]).T


def run_calibration(cal: Calibration, max_nfev: int) -> dict[str, Any]:
    u0 = cal.initial_u()
    r0 = cal.fun(u0)
    t0 = time.perf_counter()
    res = least_squares(cal.fun, u0, jac=cal.jac, bounds=(0.0, 1.0), method="trf", x_scale=1.0,
                        max_nfev=max_nfev, xtol=1e-4, ftol=1e-4, gtol=1e-6)
    better = res.cost <= 0.5 * float(r0 @ r0)
    w1 = res.fun if better else r0
    u1 = res.x if better else u0
    names = residual_names()
    r0u, r1 = r0 / cal.weights, w1 / cal.weights  # report error / tolerance, unweighted
    return {
        "fit": [p.key for p in cal.params],
        "bounds": {p.key: [p.lo, p.hi] for p in cal.params},
        "initial": cal.physical(u0), "calibrated": cal.physical(u1),
        "at_bound": [p.key for i, p in enumerate(cal.params) if u1[i] <= 1e-3 or u1[i] >= 1 - 1e-3],
        "initial_cost": 0.5 * float(r0 @ r0), "final_cost": 0.5 * float(w1 @ w1),
        "weights": {n: float(w) for n, w in zip(names, cal.weights) if w != 1.0},
        "initial_residuals": dict(zip(names, map(float, r0u))), "final_residuals": dict(zip(names, map(float, r1))),
        "targets_met": sum(1 for v in r1[:14] if abs(v) <= 1.0), "targets": 14,
        "status": int(res.status), "message": str(res.message), "nfev": int(res.nfev),
        "njev": int(res.njev or 0), "n_sims": cal.n_sims, "elapsed_s": time.perf_counter() - t0,
        "_u": u1,
    }


def _shown(ps: ParamSet) -> str:
    """A parameter set's source as the file header shows it: a shipped set by its repository
    path (plant_sim/data/NAME.toml), another file as given. No machine's absolute path goes
    into a committed file."""
    src = Path(ps.source)
    data = Path(__file__).resolve().parents[2] / "plant_sim" / "data"
    try:
        return str(src.resolve().relative_to(data.parents[1]))
    except ValueError:
        return ps.source


def describe(after_base: ParamSet, before_base: ParamSet, result: dict[str, Any], policy: str,
              roads: tuple[RoadSpec, RoadSpec]) -> dict[str, Any]:
    return {
        "generated by": "eha calibrate (tools/calibrate.py), bounded least squares against Kou et al. 2018 "
                        "Table 2 and the 2 Hz / 30 mm bench test",
        "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "policy": policy,
        "roads": f"{roads[0].describe()}; {roads[1].describe()}",
        "baseline sets": f"{_shown(before_base)} (hash {before_base.hash}), {_shown(after_base)} (hash "
                         f"{after_base.hash})",
        "fitted": ", ".join(f"{k} = {v:.6g}" for k, v in result["calibrated"].items()),
        "bounds": ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in result["bounds"].items()),
        "cost (0.5 sum (w r)^2, r = error / tolerance)": f"{result['initial_cost']:.4f} at the baseline -> "
                                                         f"{result['final_cost']:.4f}",
        "weights": ", ".join(f"{k} {v:g}" for k, v in result["weights"].items()) or "all 1",
        "targets met (|r| <= 1)": f"{result['targets_met']} of {result['targets']}",
        "residuals": ", ".join(f"{k} {v:+.3f}" for k, v in result["final_residuals"].items()),
    }


