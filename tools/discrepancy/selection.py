"""Which effect is missing: forward selection of candidates by BIC and held-out error over
segments, each accepted candidate checked against what the record can resolve
(tools.discrepancy.resolution), rivals the data cannot tell apart kept as an ambiguity group,
then a check that each named effect still passes given the others (step 3).

"Equally well" is asked where the data can answer it. Two effects part by their physics in
some segments and not in others (a compliant column and a late channel lag the damping force
alike at a few Hz and part at 10 Hz; friction and an offset part by the direction of motion,
a play and a friction by amplitude): there the two fitted models predict different forces.
Each segment is cut into TIE_PIECES pieces, and a piece separates the two when their fitted
forces differ there by at least the noise, s_b = mean((F_C - F_R)^2) / sigma^2 >=
SEPARATION_FLOOR = 1. On those pieces, the rival R's extra held-out error per sample in noise
variances, d_b = (e_R^2 - e_C^2) / sigma^2 averaged over the piece, is measured in units of the
separation, q_b = d_b / s_b: where the measured force lies along the line from the rival's
prediction (q = -1) to the chosen one's (q = +1), 0 halfway. R is clearly worse, and no
alternative, when the mean of q_b over the separating pieces is above its two-sided 95 %
Student-t bound (from the spread of q_b across pieces: two standard errors with many pieces,
far more with two or three) and the mean of d_b there is above AMBIGUITY_FLOOR = 1; otherwise
it ties. With fewer than two separating pieces nothing in the record separates them, and R
ties when the mean of d_i = (RSS_R,i - RSS_C,i) / (n_i sigma^2) over the held-out segments is
within AMBIGUITY_SIGMAS = 2 standard errors of zero (from the spread across segments) or below
AMBIGUITY_FLOOR (the two predictions differ on held-out data by less than the noise itself:
what a model error of a fraction of a sample, two discretisations of one rig, already does).
Over whole segments the spread of d_i says little: it grows with the separation from slow
segments to fast ones, so a rival far worse where the models part could pass as a tie.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import t as student_t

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
    held_out_residuals,
    held_out_rss,
)
from tools.discrepancy.record import Record
from tools.discrepancy.resolution import Resolution, check, shape_sizes

AMBIGUITY_SIGMAS = 2.0
AMBIGUITY_FLOOR = 1.0
#: pieces per segment for the separating test (a fast segment alone still gives several)
TIE_PIECES = 4
#: a piece separates two models when their fitted forces differ by this many noise variances per sample
SEPARATION_FLOOR = 1.0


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
    """The ambiguity statistics of a rival against the chosen candidate (module docstring):
    the separating pieces' test when at least two pieces separate them, else the segments'."""
    var = max(res.force_noise_n, 1e-9) ** 2
    n = np.array([s.stop - s.start for s in rec.segments], dtype=float)
    d = (np.array(rival.segment_cv) - np.array(chosen.segment_cv)) / (n * var)
    mean = float(d.mean())
    se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.inf
    limit = max(AMBIGUITY_SIGMAS * se, AMBIGUITY_FLOOR)
    out = {"mean_excess_error": mean, "standard_error": se, "limit": limit, "tied": abs(mean) <= limit,
           "rule": "segments", "separating_segments": [], "separating_pieces": 0}
    apart = (chosen.fit.pred - rival.fit.pred) ** 2 / var
    excess = (held_out_residuals(rec, rival.fit) ** 2 - held_out_residuals(rec, chosen.fit) ** 2) / var
    sep, dev, where = [], [], []
    for seg in rec.segments:
        edges = np.linspace(seg.start, seg.stop, TIE_PIECES + 1).astype(int)
        for a, b in zip(edges[:-1], edges[1:]):
            s_b = float(np.mean(apart[a:b])) if b > a else 0.0
            if s_b >= SEPARATION_FLOOR:
                sep.append(s_b)
                dev.append(float(np.mean(excess[a:b])))
                where.append(seg.index)
    if len(sep) < 2:
        return out
    q = np.array(dev) / np.array(sep)
    q_mean = float(q.mean())
    q_se = float(q.std(ddof=1) / math.sqrt(len(q)))
    q_limit = float(student_t.ppf(0.975, len(q) - 1)) * q_se
    d_mean = float(np.mean(dev))
    worse = q_mean > q_limit and d_mean > AMBIGUITY_FLOOR
    out.update({"rule": "separating pieces", "separating_segments": sorted(set(where)),
                "separating_pieces": len(q), "separation": float(np.mean(sep)),
                "separating_excess_error": d_mean, "position": q_mean, "position_standard_error": q_se,
                "position_limit": q_limit, "tied": not worse})
    return out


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
