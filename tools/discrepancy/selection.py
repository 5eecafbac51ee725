"""Which effect is missing: forward selection of candidates by BIC and held-out error over
segments, each accepted candidate checked against what the record can resolve
(tools.discrepancy.resolution), rivals the data cannot tell apart kept as an ambiguity group,
then a check that each named effect still passes given the others (step 3).

"Equally well": a rival R ties the chosen candidate C when the rival's extra held-out error,
per sample and in units of the force noise variance, d_i = (RSS_R,i - RSS_C,i) / (n_i sigma^2)
on held-out segment i, has a mean over the segments within AMBIGUITY_SIGMAS standard errors of
zero (the standard error from the spread of d_i across segments) or below AMBIGUITY_FLOOR = 1
(the two predictions differ on held-out data by less than the noise itself: what a model error
of a fraction of a sample, two discretisations of one rig, already does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tools.discrepancy.model import (
    CANDIDATES,
    MAX_EFFECTS,
    MIN_CV_GAIN,
    MIN_SEGMENT_SHARE,
    RIVAL_RSS_MARGIN,
    SHAPE_OF,
    Fit,
    _evaluate,
    composable,
    fit_model,
    held_out_rss,
)
from tools.discrepancy.record import Record
from tools.discrepancy.resolution import Resolution, check, shape_sizes

AMBIGUITY_SIGMAS = 2.0
AMBIGUITY_FLOOR = 1.0


@dataclass
class Verdict:
    name: str
    fit: Fit
    bic_drop: float
    rss_reduction: float
    cv_reduction: float
    segments_improved: int
    segment_cv_gain: list[float]
    segment_cv: list[float] = field(default_factory=list)
    accepted: bool = False          # passes the held-out test (and the BIC)
    resolution: dict = field(default_factory=dict)
    contribution_rms: float = 0.0
    #: (rival name, its refined RSS / this one's) when near-equivalent candidates were refined
    rivals: list[tuple[str, float]] = field(default_factory=list)
    #: the rivals the data cannot tell from this one, with the statistics of the tie
    alternatives: list[tuple["Verdict", dict]] = field(default_factory=list)
    step: int = 0

    @property
    def resolvable(self) -> bool:
        return bool(self.resolution.get("resolvable", False))

    @property
    def passes(self) -> bool:
        return self.accepted and self.resolvable


def judge(rec: Record, base: Fit, base_cv: np.ndarray, cand: Fit, name: str, res: Resolution) -> Verdict:
    cv = held_out_rss(rec, cand)
    gains = 1.0 - cv / np.maximum(base_cv, 1e-300)
    v = Verdict(name, cand, base.bic(rec.n) - cand.bic(rec.n), 1.0 - cand.rss / base.rss,
                1.0 - float(cv.sum() / base_cv.sum()), int(np.sum(cv < base_cv)),
                [float(g) for g in gains], [float(c) for c in cv])
    v.accepted = (v.bic_drop > 0 and v.cv_reduction >= MIN_CV_GAIN
                  and v.segments_improved >= math.ceil(MIN_SEGMENT_SHARE * len(rec.segments)))
    v.contribution_rms = float(np.sqrt(np.mean((cand.pred - base.pred) ** 2)))
    v.resolution = check(name, shape_sizes(cand), v.contribution_rms, res)
    return v


def tie(rec: Record, res: Resolution, chosen: Verdict, rival: Verdict) -> dict:
    """The ambiguity statistics of a rival against the chosen candidate (module docstring)."""
    n = np.array([s.stop - s.start for s in rec.segments], dtype=float)
    d = (np.array(rival.segment_cv) - np.array(chosen.segment_cv)) / (n * max(res.force_noise_n, 1e-9) ** 2)
    mean = float(d.mean())
    se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.inf
    limit = max(AMBIGUITY_SIGMAS * se, AMBIGUITY_FLOOR)
    return {"mean_excess_error": mean, "standard_error": se, "limit": limit, "tied": abs(mean) <= limit}


def select_effects(rec: Record, nominal: Fit, res: Resolution,
                   progress=lambda msg: None) -> tuple[Fit, list[Verdict], list[list[Verdict]]]:
    """Forward selection with the held-out and resolvability checks, then a backward check."""
    current = nominal
    current_cv = held_out_rss(rec, nominal)
    chosen: list[Verdict] = []
    steps: list[list[Verdict]] = []
    while len(current.effects) < MAX_EFFECTS:
        verdicts = []
        for name in CANDIDATES:
            if name in current.effects or not composable(current.effects + (name,)):
                continue
            cand = fit_model(rec, current.effects + (name,), current.shapes, nominal, new=name,
                             base_rss=current.rss)
            v = judge(rec, current, current_cv, cand, name, res)
            v.step = len(steps)
            verdicts.append(v)
            progress(f"  + {name}: rss -{v.rss_reduction:.1%}, held-out -{v.cv_reduction:.1%}, bic drop "
                     f"{v.bic_drop:.0f}" + ("" if v.resolvable or not v.accepted else
                                            f"; not resolvable: {v.resolution['reason']}"))
        steps.append(verdicts)
        ok = [v for v in verdicts if v.passes]
        if not ok:
            break
        # rivals that explain nearly the same (a late force channel and a soft oil column
        # both lag the damping force) are told apart only by their fully refined fits
        top = min(v.fit.rss for v in ok)
        rivals = [v for v in ok if v.fit.rss <= RIVAL_RSS_MARGIN * top]
        if len(rivals) > 1:
            for v in rivals:
                refined = judge(rec, current, current_cv,
                                fit_model(rec, v.fit.effects, v.fit.shapes, nominal, refine_all=True), v.name, res)
                refined.step = v.step
                verdicts[verdicts.index(v)] = refined
            steps[-1] = verdicts
            rivals = [v for v in verdicts if v.name in {r.name for r in rivals}]
            ok = [v for v in verdicts if v.passes]
            progress("  rivals refined: " + ", ".join(f"{v.name} rss {v.fit.rss:.6g}" for v in rivals))
            if not ok:
                break
        best = min(ok, key=lambda v: v.fit.bic(rec.n))
        if len(rivals) > 1:
            best.rivals = [(v.name, v.fit.rss / best.fit.rss) for v in rivals if v is not best]
        for v in ok:
            if v is not best:
                stats = tie(rec, res, best, v)
                if stats["tied"]:
                    best.alternatives.append((v, stats))
        if best.alternatives:
            progress(f"  {best.name} cannot be told from " + ", ".join(a.name for a, _ in best.alternatives))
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
            v = judge(rec, reduced, held_out_rss(rec, reduced), current, name, res)
            if not v.passes:
                progress(f"  - {name}: no longer needed with {', '.join(others)}")
                current = reduced
                chosen = [c for c in chosen if c.name != name]
            else:
                for c in chosen:
                    if c.name == name:
                        c.bic_drop, c.rss_reduction, c.cv_reduction = v.bic_drop, v.rss_reduction, v.cv_reduction
                        c.segments_improved, c.segment_cv_gain = v.segments_improved, v.segment_cv_gain
    # a rival that is named itself (at a later step) is no alternative to anything
    named = {c.name for c in chosen}
    for c in chosen:
        c.alternatives = [(a, st) for a, st in c.alternatives if a.name not in named]
    return current, chosen, steps
