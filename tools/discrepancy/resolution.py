"""What the record can resolve (step 3 of tools.discrepancy): the limits an effect's fitted size
must clear before it is named, each stated from the record itself.

* sensor_delay: the delay must be at least one sample period. A shorter one cannot be told
  from how the record was sampled and differentiated (two discretisations of the same motion
  differ by a fraction of a sample); it is reported as a timing note, never named.
* backlash: three limits, the largest binds. (1) The gap must exceed the displacement
  channel's resolution and noise, LSB + 3 sigma_x (the LSB is the smallest step between
  recorded displacement values, sigma_x the scatter of the displacement about a local cubic
  over the derivative window). (2) The lost motion must last a sample: after a reversal of
  x = A cos(w t) the rod crosses the gap g in t_g = acos(1 - g / A) / w, at least one sample
  period dt in some segment: g >= min over segments of A (1 - cos(w dt)). (3) The damping
  force the play takes away must stand above the force noise, the rule every effect has, here
  solved for the gap: while the rod crosses the play the damping path loses c A w sin(w t),
  which summed over both reversals of each of the N cycles of every segment (sin w t ~ w t,
  g << A) has the RMS over a record of T seconds
      RMS^2 = 2 c^2 (2 g)^(3/2) sum(N w sqrt(A)) / (3 T),
  and RMS = sigma_F gives the smallest gap the record resolves,
      g_F = 1/2 (3 T sigma_F^2 / (2 c^2 sum(N w sqrt(A))))^(2/3):
  it grows with the force noise as sigma_F^(4/3), falls with amplitude and frequency, and not
  with the sampling rate (more samples in each crossing, and as many more in the record); c
  is the nominal fit's damping. On 0.5-3 Hz at 30 mm with c = 1.5 kN s/m and 3 N of noise, g_F
  is about 80 um.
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
    #: the nominal fit's damping c (N s/m), the slope of the law at rest
    damping_n_s_per_m: float = 0.0
    #: (frequency Hz, amplitude m, cycles) of each segment
    excitation: tuple[tuple[float, float, float], ...] = ()
    record_s: float = 0.0

    def to_dict(self) -> dict:
        return {"sample_period_s": self.sample_period_s, "force_noise_floor_n": self.force_noise_n,
                "displacement_lsb_m": self.displacement_lsb_m, "displacement_noise_m": self.displacement_noise_m,
                "excitation_min_hz": self.f_min_hz, "excitation_max_hz": self.f_max_hz,
                "damping_n_s_per_m": self.damping_n_s_per_m, "record_s": self.record_s,
                "backlash_limits_m": {"displacement": self.gap_displacement_limit(),
                                      "one_sample": self.gap_sample_limit(),
                                      "force_noise": self.gap_force_limit()}}

    def gap_displacement_limit(self) -> float:
        """LSB + GAP_NOISE_SIGMAS sigma_x (module docstring, backlash (1))."""
        return self.displacement_lsb_m + GAP_NOISE_SIGMAS * self.displacement_noise_m

    def gap_sample_limit(self) -> float:
        """The gap whose crossing lasts one sample period in the most favourable segment (2)."""
        gaps = [amp * (1.0 - math.cos(2 * math.pi * f * self.sample_period_s))
                for f, amp, _ in self.excitation if f > 0 and amp > 0]
        return min(gaps) if gaps else 0.0

    def gap_force_limit(self) -> float:
        """g_F, the gap whose lost damping force has the RMS of the force noise (3)."""
        drive = sum(cycles * 2 * math.pi * f * math.sqrt(amp) for f, amp, cycles in self.excitation
                    if f > 0 and amp > 0)
        c = self.damping_n_s_per_m
        if drive <= 0 or c <= 0 or self.record_s <= 0:
            return math.inf
        return 0.5 * (3.0 * self.record_s * self.force_noise_n ** 2 / (2.0 * c * c * drive)) ** (2.0 / 3.0)

    def play_force_rms(self, gap_m: float) -> float:
        """The RMS over the record of the damping force a play of `gap_m` takes away (3)."""
        drive = sum(cycles * 2 * math.pi * f * math.sqrt(amp) for f, amp, cycles in self.excitation
                    if f > 0 and amp > 0)
        if self.record_s <= 0:
            return 0.0
        c = self.damping_n_s_per_m
        return math.sqrt(2.0 * c * c * (2.0 * gap_m) ** 1.5 * drive / (3.0 * self.record_s))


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
    excitation = tuple((s.frequency_hz, s.amplitude_m, float(rec.t[s.stop - 1] - rec.t[s.start]) * s.frequency_hz)
                       for s in rec.segments)
    c = float((rec.nominal_coef or {}).get("c", 0.0))
    return Resolution(rec.sample_period_s, force_noise_n, *displacement_resolution(rec.x, rec.sample_period_s),
                      min(freqs) if freqs else 0.0, max(freqs) if freqs else 0.0, max(c, 0.0), excitation,
                      float(sum(rec.t[s.stop - 1] - rec.t[s.start] for s in rec.segments)))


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
        for rule, lim in (("gap >= displacement LSB + 3 sigma of its noise", res.gap_displacement_limit()),
                          ("gap >= A (1 - cos(2 pi f dt)): the lost motion lasts a sample period",
                           res.gap_sample_limit()),
                          ("gap >= 1/2 (3 T sigma_F^2 / (2 c^2 sum(N 2 pi f sqrt(A))))^(2/3): the damping force "
                           "it takes away has the RMS of the force noise", res.gap_force_limit())):
            rules.append({"rule": rule, "value": g, "limit": lim, "margin": g / lim if lim > 0 else math.inf})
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
