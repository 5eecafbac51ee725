"""The workflow itself: `analyse(test, params)` runs steps 1 to 5 (tools.discrepancy says what
each step does and what the JSON holds) and returns the `Result`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from eha_common.errors import InputError
from plant_sim.params import ParamSet
from tools.discrepancy.diagnostics import (
    nominal_ci,
    nrmse,
    residual_diagnostics,
    robust_noise_floor,
    segment_harmonics,
    signature,
)
from tools.discrepancy.experiment import design_next_experiment
from tools.discrepancy.model import (
    CANDIDATES,
    MIN_CV_GAIN,
    MIN_SEGMENT_SHARE,
    SHAPE_OF,
    Fit,
    Shapes,
    _evaluate,
    fit_model,
)
from tools.discrepancy.physical import effect_parameters, physical, plant_prediction
from tools.discrepancy.record import Record, prepare, prepare_parts
from tools.discrepancy.resolution import Resolution, check, resolution_of, shape_sizes
from tools.discrepancy.selection import (
    AMBIGUITY_FLOOR,
    AMBIGUITY_SIGMAS,
    SEPARATION_FLOOR,
    TIE_PIECES,
    Verdict,
    select_effects,
)
from tools.discrepancy.timing import LAG_RECHECK_SAMPLES, align
from tools.forcetest.file import ForceTest
from tools.forcetest.identify import identify


@dataclass
class Result:
    report: dict
    rec: Record
    nominal: Fit
    final: Fit
    pred_before: np.ndarray
    pred_after: np.ndarray
    lines: list[str] = field(default_factory=list)


def analyse(test: ForceTest | list[ForceTest], params: ParamSet, progress=lambda msg: None) -> Result:
    """The whole workflow on one force test (steps 1 to 5 of tools.discrepancy).

    Parameters
    ----------
    test : ForceTest or list of ForceTest
        The force test (tools.forcetest.file.read_forcetest); a list is one record of several parts
        (a test and the follow-up segments appended to it), each differentiated on its own.
    params : ParamSet
        The machine constants that turn fitted shapes into rig units.
    progress : callable
        Called with one line of progress per step.

    Returns
    -------
    Result
        `report` is the JSON of the command (effects, gap_before, gap_after, nominal,
        segments); the fits are kept for the plot.

    Raises
    ------
    InputError
        A record too short to hold out segments, naming the file.
    """
    tests = test if isinstance(test, list) else [test]
    rec = prepare_parts(tests, params) if len(tests) > 1 else prepare(tests[0], params)
    if len(rec.segments) < 2:
        raise InputError(f"{tests[0].source}: too short to hold out segments ({rec.n} samples); "
                         "expected several cycles of the imposed sine")
    raw = rec
    rec, alignment = align(raw)
    progress(f"  channel timing: {alignment.reason} ({alignment.lag_samples:+.3g} samples)")
    nominal, resid0, res, final, chosen, steps = _fit_record(rec, progress)
    if final.effects:
        # the nominal model's lag is checked with the selected one, its shapes refitted on the
        # unaligned record: an effect the nominal model lacks can pull the estimate
        # (tools.discrepancy.timing); a different answer is a new pass
        shapes = final.shapes
        if alignment.applied:  # the selected model's shapes refitted on the record as it came
            nominal_raw = _evaluate(raw, (), Shapes(), 0)
            raw.nominal_coef = dict(nominal_raw.coef)
            shapes = fit_model(raw, final.effects, final.shapes, nominal_raw, refine_all=True).shapes
        rec2, again = align(raw, final.effects, shapes)
        if again.applied != alignment.applied or (
                again.applied and abs(again.lag_samples - alignment.lag_samples) > LAG_RECHECK_SAMPLES):
            progress(f"  channel timing with {', '.join(final.effects)}: {again.reason} "
                     f"({again.lag_samples:+.3g} samples); selecting again")
            rec, alignment = rec2, again
            rec.cache.clear()  # its columns were built on the first pass's nominal law
            nominal, resid0, res, final, chosen, steps = _fit_record(rec, progress)
        elif not again.applied and not alignment.applied and "sensor_delay" not in final.effects:
            # the record stays as it came either way, and the selected model's estimate is the
            # one that has the effects in it: a play's lost motion, which the nominal model
            # reads as a lag of a sample or more, is the play's (a named delay takes the lag
            # into the model, so there the nominal estimate stands)
            progress(f"  channel timing with {', '.join(final.effects)}: {again.reason} "
                     f"({again.lag_samples:+.3g} samples)")
            alignment = again
    pred_after = plant_prediction(rec, final) if final.effects else nominal.pred
    gap_before, gap_after = nrmse(rec.f, nominal.pred), nrmse(rec.f, pred_after)
    effects_out = []
    groups = []
    for v in sorted(chosen, key=lambda c: CANDIDATES.index(c.name)):
        step = next((st for st in steps if any(x is v for x in st)), [])
        contribution = pred_after - plant_prediction(rec, final, without=v.name)
        contribution_rms = float(np.sqrt(np.mean(contribution ** 2)))
        alternatives = []
        for alt, stats in v.alternatives:
            rival = _rival_model(rec, final, v.name, alt, nominal)
            rival_pred = plant_prediction(rec, rival)
            alternatives.append({
                "name": alt.name,
                "parameters": effect_parameters(rec, rival, alt.name),
                "residual_ratio": rival.rss / final.rss,
                "held_out_rss_reduction": alt.cv_reduction,
                "gap_after": nrmse(rec.f, rival_pred),
                "mean_held_out_excess_error": stats["mean_excess_error"],
                "standard_error": stats["standard_error"],
                "tie_limit": stats["limit"],
                "tie_rule": stats["rule"],
                "separating_segments": stats["separating_segments"],
                "separating_pieces": stats["separating_pieces"],
                "separation": stats.get("separation"),
                "separating_excess_error": stats.get("separating_excess_error"),
                "position": stats.get("position"),
                "position_limit": stats.get("position_limit"),
            })
            groups.append((v.name, alt.name, final, rival))
        effects_out.append({
            "name": v.name,
            "parameters": effect_parameters(rec, final, v.name),
            "alternatives": alternatives,
            "evidence": {
                "resolvability": check(v.name, shape_sizes(final), contribution_rms, res),
                "bic_drop": v.bic_drop,
                "rss_reduction": v.rss_reduction,
                "held_out_rss_reduction": v.cv_reduction,
                "segments_improved": v.segments_improved,
                "segments_total": len(rec.segments),
                "held_out_gain_per_segment": v.segment_cv_gain,
                "contribution_rms_n": contribution_rms,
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
    rls = identify(tests[0]).to_dict()  # the paper's recursive estimate of the first part
    rls.pop("trajectory")
    nominal_out = {
        "model": "F = ks x + c v + C2 v|v|",
        # the paper's recursive estimate (eha identify, forgetting memory 5 s) beside the batch fit
        "rls": rls,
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
                                  "segments_improved": x.segments_improved, "accepted": x.accepted,
                                  "resolvable": x.resolvable, "contribution_rms_n": x.contribution_rms,
                                  "resolvability_reason": x.resolution.get("reason")}
                                 for x in step] for step in steps]},
    }
    named = {v.name for v in chosen}
    candidates, notes = [], ([alignment.note()] if alignment.applied else [])
    for st in steps:
        for x in st:
            if x.name in named and any(x is c for c in chosen):
                continue
            if not x.accepted:
                continue
            why = x.resolution.get("reason") if not x.resolvable else None
            if why is None:
                tied = [c.name for c in chosen if any(a is x for a, _ in c.alternatives)]
                winner = next((c.name for c in chosen if c.step == x.step), None)
                why = (f"ties with {tied[0]} (listed as its alternative)" if tied
                       else f"passes, but {winner} explains the record better" if winner else "not needed")
            candidates.append({"name": x.name, "step": x.step, "parameters": effect_parameters(rec, x.fit, x.name),
                               "held_out_rss_reduction": x.cv_reduction, "bic_drop": x.bic_drop,
                               "resolvable": x.resolvable, "resolvability": x.resolution, "reason": why})
            if x.name == "sensor_delay" and not x.resolvable and x.fit.shapes.delay_s < res.sample_period_s:
                notes.append({"kind": "timing", "aligned": False, "delay_s": x.fit.shapes.delay_s,
                              "delay_samples": x.fit.shapes.delay_s / res.sample_period_s,
                              "delay_ms": 1e3 * x.fit.shapes.delay_s, "sample_period_s": res.sample_period_s,
                              "text": f"the force channel fits {1e3 * x.fit.shapes.delay_s:.3g} ms behind the "
                                      f"displacement, less than the {1e3 * res.sample_period_s:.3g} ms sample period: "
                                      "a property of how the record was sampled and differentiated, not named"})
    next_experiment = None
    if groups:
        progress("  designing the test that tells the group apart")
        next_experiment = design_next_experiment(rec, groups, res)
    nominal_out["resolution"] = res.to_dict()
    nominal_out["alignment"] = alignment.to_dict()
    nominal_out["selection"]["ambiguity"] = (
        "on the pieces (%d a segment) where the two fitted forces differ by >= %.0f noise variance per sample, a "
        "rival is no alternative when the measured force lies on the chosen side of halfway between them beyond "
        "the 95 %% Student-t bound (from the spread across pieces) and its extra held-out error there exceeds "
        "%.2f noise variances per sample; with fewer than two such pieces it ties when its extra held-out error "
        "per sample, in noise variances, averaged over segments, is within %.0f standard errors of 0 (from its "
        "spread across segments) or below %.2f"
        % (TIE_PIECES, SEPARATION_FLOOR, AMBIGUITY_FLOOR, AMBIGUITY_SIGMAS, AMBIGUITY_FLOOR))
    report = _finite({"effects": effects_out, "gap_before": gap_before, "gap_after": gap_after,
                      "nominal": nominal_out, "segments": segments_out, "candidates": candidates,
                      "notes": notes, "next_experiment": next_experiment})
    return Result(report, rec, nominal, final, nominal.pred, pred_after)


def _fit_record(rec: Record, progress) -> tuple[Fit, np.ndarray, Resolution, Fit, list[Verdict], list]:
    """Steps 1 to 3 on a record: the nominal fit, its residual, the record's resolution, and
    the selection (the final model refined)."""
    nominal = _evaluate(rec, (), Shapes(), 0)
    rec.nominal_coef = dict(nominal.coef)
    resid0 = rec.f - nominal.pred
    res = resolution_of(rec, robust_noise_floor(resid0))
    final, chosen, steps = select_effects(rec, nominal, res, progress)
    if any(e in SHAPE_OF for e in final.effects) and not final.refined:
        final = fit_model(rec, final.effects, final.shapes, nominal, refine_all=True)
    return nominal, resid0, res, final, chosen, steps


def _rival_model(rec: Record, final: Fit, chosen: str, alt: Verdict, nominal: Fit) -> Fit:
    """The final model with the chosen effect of a group replaced by its rival, refined."""
    effects = tuple(e for e in final.effects if e != chosen) + (alt.name,)
    if effects == alt.fit.effects and alt.fit.refined:
        return alt.fit
    return fit_model(rec, effects, alt.fit.shapes, nominal, refine_all=True)


def _finite(obj):
    """JSON has no NaN: a statistic that does not exist (a flat segment) becomes null."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj

