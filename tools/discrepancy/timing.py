"""The timing between the force and the displacement channels (step 1 of tools.discrepancy,
before the nominal fit): a lag shorter than one sample period is a property of the acquisition
(an integrating force ADC reports the mean over each sample interval, about half a sample late;
two converters latch at slightly different instants), not a physical effect, and no candidate
may name it (tools.discrepancy.resolution). It is estimated once from the record and the force
channel is moved by it, so that the nominal fit, every candidate and both gaps see the same
aligned record.

The estimate: the nominal model F = ks x + c v + C2 v|v| fitted to the force advanced by a trial
lag (away from the velocity reversals, where a friction step or a play decides the residual by
the instant it flips), the lag that minimises the residual found on a grid of LAG_SEARCH_SAMPLES either side plus
a bounded Brent step. The shift is a fractional delay by the discrete Fourier transform (an
all-pass: white noise stays white with its variance, so the noise floor is untouched), on the
force less the straight line through its first and last samples (no jump where the record wraps
round), the line shifted exactly. The lag is applied when it lies in [-1, +1) sample periods,
is at least LAG_MIN_SAMPLES, and lowers the Bayesian information criterion (one parameter
more). A lag of a whole sample or more is left alone: it is what the sensor_delay candidate and
its resolvability rule are for, and the search reaches beyond one sample so that such a lag is
not cut down to one sample and half aligned away. With several parts (a follow-up appended)
one lag in seconds is fitted to the whole record and each part is moved by it on its own time
base.

An effect the nominal model lacks can pull its lag (a progressive spring or a play changes the
force's shape from segment to segment, as a lag does): once effects are selected, the lag is
estimated again on the unaligned record with the selected model (its shape parameters refitted
on that record first, so that a shape bent by the first lag does not hold it), and where that answer
differs (applied or not, or by more than LAG_RECHECK_SAMPLES) the record is aligned by it and
the selection runs again, so that one alignment serves the nominal fit, every candidate and both
gaps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import minimize_scalar

from plant_sim import effects as fx
from tools.discrepancy.model import Shapes, _columns, _solve_gram
from tools.discrepancy.record import Record

#: the lag search reaches this many sample periods either side
LAG_SEARCH_SAMPLES = 3.0
#: lags in [-LAG_LIMIT_SAMPLES, +LAG_LIMIT_SAMPLES) sample periods are aligned
LAG_LIMIT_SAMPLES = 1.0
GRID_POINTS = 25
#: samples slower than this share of their segment's peak velocity are left out of the lag's fit
REVERSAL_SHARE = 0.1
#: the selected model's lag may differ from the nominal model's by this much (samples) before
#: the record is aligned anew and the selection repeated
LAG_RECHECK_SAMPLES = 0.1
#: a lag shorter than this (samples) is not applied: on records sampled in step, effects the
#: model holds only to a sample (a friction step's flip, a column discretised otherwise) move
#: the estimate by a few hundredths of a sample (up to 0.08 measured), and an integrating ADC's
#: lag is a quarter sample or more
LAG_MIN_SAMPLES = 0.1
#: with a play in the model, the samples where a play this many times its gap is open are left out
PLAY_MARGIN = 1.5


def advance(values: np.ndarray, lag_samples: float) -> np.ndarray:
    """values(n + lag) on the same sample grid (lag in samples, fractional, either sign): what
    the channel would have recorded `lag` samples later in its own time, i.e. a late channel
    moved back into step. Fourier all-pass on the values less their end-to-end line."""
    n = len(values)
    if lag_samples == 0.0 or n < 3:
        return np.array(values, dtype=float)
    slope = (float(values[-1]) - float(values[0])) / (n - 1)
    line = float(values[0]) + slope * np.arange(n)
    spec = np.fft.rfft(values - line)
    phase = np.exp(2j * math.pi * np.fft.rfftfreq(n) * lag_samples)
    return np.fft.irfft(spec * phase, n) + line + slope * lag_samples


@dataclass(frozen=True)
class Alignment:
    lag_s: float
    sample_period_s: float
    applied: bool
    bic_drop: float
    rss_reduction: float
    reason: str
    model: tuple[str, ...] = ()

    @property
    def lag_samples(self) -> float:
        return self.lag_s / self.sample_period_s

    def to_dict(self) -> dict:
        return {"lag_s": self.lag_s, "lag_samples": self.lag_samples, "lag_ms": 1e3 * self.lag_s,
                "sample_period_s": self.sample_period_s, "applied": self.applied, "bic_drop": self.bic_drop,
                "rss_reduction": self.rss_reduction,
                "limit_samples": [-LAG_LIMIT_SAMPLES, LAG_LIMIT_SAMPLES],
                "search_samples": [-LAG_SEARCH_SAMPLES, LAG_SEARCH_SAMPLES], "reason": self.reason,
                "estimated_with": list(self.model)}

    def note(self) -> dict:
        """The timing note of an applied alignment (the JSON's notes[i])."""
        return {"kind": "timing", "aligned": True, "delay_s": self.lag_s, "delay_samples": self.lag_samples,
                "delay_ms": 1e3 * self.lag_s, "sample_period_s": self.sample_period_s,
                "text": f"the force channel lags the displacement by {self.lag_samples:.3g} samples "
                        f"({1e3 * self.lag_s:.3g} ms), less than one sample period: a property of the acquisition, "
                        "not named; the record was aligned by it before the nominal fit"}


def _shifted_force(rec: Record, lag_s: float) -> np.ndarray:
    parts = rec.parts or [(0, rec.n, rec.sample_period_s)]
    return np.concatenate([advance(rec.f[a:b], lag_s / dt) for a, b, dt in parts])


def smooth_samples(rec: Record, gap_m: float = 0.0) -> np.ndarray:
    """The samples the lag is estimated on: all but those near a velocity reversal (|v| below
    REVERSAL_SHARE of the segment's peak), where a dry-friction step or a play flips between
    two samples and the instant it flips, not a lag of the channel, decides the residual.
    With a play of `gap_m` in the model, also those where a play PLAY_MARGIN times as wide
    would still be open: the force rises late after each reversal there, by the lost motion,
    which a lag half mimics; a gap fitted a little too wide (it takes up part of a lag when
    the shapes are refitted on the record as it came) then does not bend the lag."""
    keep = np.ones(rec.n, dtype=bool)
    for s in rec.segments:
        sl = slice(s.start, s.stop)
        peak = float(np.max(np.abs(rec.v[sl])))
        keep[sl] = np.abs(rec.v[sl]) >= REVERSAL_SHARE * peak
    if gap_m > 0.0:
        keep &= fx.backlash_record(rec.x_smooth, rec.v, PLAY_MARGIN * gap_m) != 0.0
    return keep


def align(rec: Record, effects: tuple[str, ...] = (), shapes: Shapes | None = None) -> tuple[Record, Alignment]:
    """The record with its force channel moved by the estimated sub-sample lag (or unchanged),
    and the estimate (module docstring), with the nominal model or, given `effects` and their
    `shapes`, with that model (its linear coefficients refitted at each trial lag)."""
    dt = rec.sample_period_s
    _, mat, lo, hi = _columns(rec, tuple(effects), shapes or Shapes())
    smooth = smooth_samples(rec, (shapes or Shapes()).gap_m if "backlash" in effects else 0.0)
    mat = mat[smooth]
    gram = mat.T @ mat

    def rss(lag_s: float) -> float:
        f = _shifted_force(rec, lag_s)[smooth]
        coef = _solve_gram(gram, mat.T @ f, lo, hi)
        return float(np.sum((f - mat @ coef) ** 2))

    grid = np.linspace(-LAG_SEARCH_SAMPLES, LAG_SEARCH_SAMPLES, GRID_POINTS) * dt
    vals = [rss(float(g)) for g in grid]
    k = int(np.argmin(vals))
    lag, best = float(grid[k]), vals[k]
    res = minimize_scalar(rss, bounds=(float(grid[max(k - 1, 0)]), float(grid[min(k + 1, GRID_POINTS - 1)])),
                          method="bounded", options={"xatol": 1e-3 * dt})
    if res.fun < best:
        lag, best = float(res.x), float(res.fun)
    rss0 = rss(0.0)
    bic_drop = rec.n * math.log(max(rss0, 1e-300) / max(best, 1e-300)) - math.log(rec.n)
    samples = lag / dt
    inside = -LAG_LIMIT_SAMPLES <= samples < LAG_LIMIT_SAMPLES
    if not inside:
        edge = ", at the search limit" if k in (0, GRID_POINTS - 1) else ""
        reason = (f"a lag of {samples:.3g} samples (a whole sample or more{edge}) is left to the sensor_delay "
                  "candidate and its resolvability rule")
    elif bic_drop <= 0:
        reason = "the lag does not lower the information criterion: the record is in step"
    elif abs(samples) < LAG_MIN_SAMPLES:
        reason = (f"a lag of {samples:.3g} samples is below the {LAG_MIN_SAMPLES:g} sample the estimate resolves: "
                  "the record is in step")
    else:
        reason = "aligned: a lag shorter than one sample period is a property of the acquisition"
    applied = inside and bic_drop > 0 and abs(samples) >= LAG_MIN_SAMPLES
    out = replace(rec, f=_shifted_force(rec, lag), cache={}) if applied else rec
    return out, Alignment(lag, dt, applied, bic_drop, 1.0 - best / rss0 if rss0 > 0 else 0.0, reason, tuple(effects))
