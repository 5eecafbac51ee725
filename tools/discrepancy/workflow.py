"""The workflow itself: `analyse(test, params)` runs steps 1 to 5 (tools.discrepancy says what
each step does and what the JSON holds) and returns the `Result`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from eha_common.errors import InputError
from plant_sim.params import ParamSet
from tools.discrepancy.diagnostics import nominal_ci, nrmse, residual_diagnostics, segment_harmonics, signature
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
from tools.discrepancy.record import Record, prepare
from tools.discrepancy.selection import select_effects
from tools.forcetest import ForceTest
from tools.identify import identify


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
    """The whole workflow on one force test (steps 1 to 5 of tools.discrepancy).

    Parameters
    ----------
    test : ForceTest
        The force test (tools.forcetest.read_forcetest).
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
    rls = identify(test).to_dict()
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

