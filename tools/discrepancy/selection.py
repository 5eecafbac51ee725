"""Which effect is missing: forward selection of candidates by BIC and held-out error over
segments, then a check that each named effect still passes given the others (step 3)."""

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
    fit_model,
    held_out_rss,
)
from tools.discrepancy.record import Record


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


def select_effects(rec: Record, nominal: Fit,
                   progress=lambda msg: None) -> tuple[Fit, list[Verdict], list[list[Verdict]]]:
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
