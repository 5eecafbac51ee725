"""What the record can resolve (step 3 of tools.discrepancy): the limits an effect's fitted size
must clear before it is named, each stated from the record itself.

* sensor_delay: the delay must be at least one sample period. A shorter one cannot be told
  from how the record was sampled and differentiated (two discretisations of the same motion
  differ by a fraction of a sample); it is reported as a timing note, never named.
* backlash: the gap must exceed the displacement channel's resolution and noise, LSB + 3
  sigma_x (the LSB is the smallest step between recorded displacement values, sigma_x the
  scatter of the displacement about a local cubic over the derivative window).
* oil_compressibility: the column's time constant tau = c / k must lie within the record's
  band: its corner 1/(2 pi tau) between the lowest excitation frequency and fs / (2 pi), the
  corner of a one-sample lag (dt <= tau <= 1 / (2 pi f_min)).
* every effect (and alone for the force terms: friction, offset, rotor mass, rectifier drop,
  leakage, progressive spring, damping drift): its force contribution, the RMS change it
  makes in the fitted force, must exceed the force noise floor (the white noise RMS of the
  nominal residual, from its second differences).

`margin` is the fitted size over its limit (>= 1 resolvable); the evidence carries the rule,
the limit, the margin and, for an unresolvable fit, the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.discrepancy.record import Record

#: the gap must exceed LSB + this many standard deviations of the displacement noise
GAP_NOISE_SIGMAS = 3.0


@dataclass(frozen=True)
class Resolution:
    sample_period_s: float
    force_noise_n: float
    displacement_lsb_m: float
    displacement_noise_m: float
    f_min_hz: float
    f_max_hz: float

    def to_dict(self) -> dict:
        return {"sample_period_s": self.sample_period_s, "force_noise_floor_n": self.force_noise_n,
                "displacement_lsb_m": self.displacement_lsb_m, "displacement_noise_m": self.displacement_noise_m,
                "excitation_min_hz": self.f_min_hz, "excitation_max_hz": self.f_max_hz}


def displacement_resolution(x: np.ndarray, dt: float) -> tuple[float, float]:
    """(LSB, noise RMS) of a displacement channel."""
    from scipy.signal import savgol_filter

    steps = np.diff(np.unique(np.round(x, 12)))
    steps = steps[steps > 1e-12]
    lsb = float(np.min(steps)) if steps.size else 0.0
    win = max(5, int(round(0.025 / dt)) | 1)
    win = min(win, len(x) - (1 - len(x) % 2))
    smooth = savgol_filter(x, win, 3)
    # a cubic over `win` points takes 4 of its degrees of freedom out of the scatter
    noise = float(np.std(x - smooth) * math.sqrt(win / max(win - 4, 1)))
    return lsb, noise


def resolution_of(rec: Record, force_noise_n: float) -> Resolution:
    freqs = [s.frequency_hz for s in rec.segments if s.frequency_hz > 0]
    return Resolution(rec.sample_period_s, force_noise_n, *displacement_resolution(rec.x, rec.sample_period_s),
                      min(freqs) if freqs else 0.0, max(freqs) if freqs else 0.0)


def check(name: str, size: dict[str, float], contribution_rms_n: float, res: Resolution) -> dict:
    """The resolvability of one fitted effect: {rules: [...], resolvable, margin, reason}.
    `size` holds the shape parameters that have a limit of their own (delay_s, gap_m, tau_s)."""
    rules = [{"rule": "force contribution >= force noise floor", "value": contribution_rms_n,
              "limit": res.force_noise_n,
              "margin": contribution_rms_n / res.force_noise_n if res.force_noise_n > 0 else math.inf}]
    if name == "sensor_delay":
        d = size["delay_s"]
        rules.append({"rule": "delay >= one sample period", "value": d, "limit": res.sample_period_s,
                      "margin": d / res.sample_period_s})
    elif name == "backlash":
        g = size["gap_m"]
        lim = res.displacement_lsb_m + GAP_NOISE_SIGMAS * res.displacement_noise_m
        rules.append({"rule": "gap >= displacement LSB + 3 sigma of its noise", "value": g, "limit": lim,
                      "margin": g / lim if lim > 0 else math.inf})
    elif name == "oil_compressibility":
        tau = size["tau_s"]
        upper = 1.0 / (2 * math.pi * res.f_min_hz) if res.f_min_hz > 0 else math.inf
        rules.append({"rule": "time constant >= one sample period (corner below fs / 2 pi)", "value": tau,
                      "limit": res.sample_period_s, "margin": tau / res.sample_period_s})
        rules.append({"rule": "time constant <= 1 / (2 pi f_min) (corner above the lowest excitation frequency)",
                      "value": tau, "limit": upper, "margin": upper / tau if tau > 0 else math.inf})
    margin = min(r["margin"] for r in rules)
    failed = [r for r in rules if r["margin"] < 1.0]
    reason = "; ".join(f"{r['rule']} fails: {r['value']:.4g} vs {r['limit']:.4g}" for r in failed)
    return {"rules": rules, "resolvable": not failed, "margin": margin, "reason": reason or None}


def shape_sizes(fit) -> dict[str, float]:
    sh = fit.shapes
    return {"delay_s": sh.delay_s, "gap_m": sh.gap_m, "tau_s": sh.oil_tau_s}
