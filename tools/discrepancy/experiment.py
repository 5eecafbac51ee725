"""The next experiment for an ambiguity group (step 3 of tools.discrepancy): the sine segment
where the fitted rival models' predicted forces differ most relative to the force noise,
inside the bench-mode plant's limits (plant_sim.bench.TABLE_LIMITS).

Each rival is the final model with the group's chosen effect replaced by the rival, refitted
on the record. For frequencies on a geometric grid of TABLE_LIMITS' band and amplitudes up to
what the stroke and velocity limits allow (the largest one and half of it), both models
predict the force of the segment the table would run (faded in and out as plant_sim.bench
does) at the DAQ's sample period; a pair whose predicted peak force exceeds the force limit is
skipped. The score is the RMS difference of the two predictions over the noise floor. The
length is the number of whole cycles that makes the summed squared difference EVIDENCE_Z^2
times the noise variance, at least MIN_CYCLES and MIN_DURATION_S (the appended segment is held
out in four pieces) and within the length limit.
"""

from __future__ import annotations

import math

import numpy as np

from plant_sim.bench import TABLE_LIMITS, SineSegment, motion_record
from tools.discrepancy.physical import predict_motion
from tools.discrepancy.record import Record
from tools.discrepancy.resolution import Resolution

EVIDENCE_Z = 30.0
MIN_CYCLES = 8
#: and at least this long: four held-out pieces of a second each, whatever the frequency
MIN_DURATION_S = 4.0
N_FREQUENCIES = 18
DESIGN_CYCLES = 3


def _predict(fit, rec: Record, seg: SineSegment) -> tuple[np.ndarray, np.ndarray]:
    dt = TABLE_LIMITS.sample_period_s
    t = np.arange(0.0, seg.duration_s, dt)
    x, v, a = motion_record((seg,), t)
    return t, predict_motion(fit, rec, t, x, v, a)


def design_next_experiment(rec: Record, groups: list, res: Resolution) -> dict:
    """The segment for the first group [(chosen name, rival name, chosen fit, rival fit), ...];
    the other groups are scored on the same segment."""
    lim = TABLE_LIMITS
    chosen, rival, fa, fb = groups[0]
    noise = max(res.force_noise_n, 1e-3)
    best = None
    for f in np.geomspace(max(0.5, lim.frequency_min_hz), lim.frequency_max_hz, N_FREQUENCIES):
        amp_max = min(lim.stroke_m, lim.velocity_m_s / (2 * math.pi * f))
        for amp in (amp_max, 0.5 * amp_max):
            seg = SineSegment(float(f), float(amp), DESIGN_CYCLES)
            t, pa = _predict(fa, rec, seg)
            _, pb = _predict(fb, rec, seg)
            if max(np.max(np.abs(pa)), np.max(np.abs(pb))) > lim.force_n:
                continue
            # the steady middle cycle (the fades are the same on both)
            mid = (t >= 1.0 / f) & (t < 2.0 / f)
            score = float(np.sqrt(np.mean((pa[mid] - pb[mid]) ** 2)) / noise)
            if best is None or score > best[0]:
                best = (score, float(f), float(amp), float(max(np.max(np.abs(pa)), np.max(np.abs(pb)))))
    if best is None:
        return {"group": [chosen, rival], "possible": False,
                "reason": "every segment within the table's limits exceeds its force limit"}
    score, f, amp, peak = best
    per_cycle = (1.0 / f) / lim.sample_period_s * score * score
    cycles = max(MIN_CYCLES, int(math.ceil(MIN_DURATION_S * f)),
                 int(math.ceil(EVIDENCE_Z ** 2 / max(per_cycle, 1e-300))) + 2)
    cycles = min(cycles, int(lim.duration_max_s * f))
    duration = cycles / f
    return {"group": [chosen, rival], "possible": True,
            "frequency_hz": f, "amplitude_m": amp, "cycles": cycles, "duration_s": duration,
            "peak_velocity_m_s": 2 * math.pi * f * amp, "predicted_peak_force_n": peak,
            "separation_rms_n": score * noise, "separation_over_noise": score,
            "expected_evidence_z": math.sqrt(max(cycles - 2, 0) * per_cycle),
            "noise_floor_n": noise,
            "segments_flag": f"{f:.6g}:{amp:.6g}:{duration:.9g}",
            "limits": {"stroke_m": lim.stroke_m, "velocity_m_s": lim.velocity_m_s, "force_n": lim.force_n,
                       "frequency_hz": [lim.frequency_min_hz, lim.frequency_max_hz],
                       "duration_max_s": lim.duration_max_s}}
