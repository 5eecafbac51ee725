"""Ride comfort as the field measures it: the ISO 2631-1 frequency weighting Wk of the vertical
sprung-mass acceleration, and the split of the unweighted acceleration's RMS into bands.

Wk (ISO 2631-1:1997, Annex A, Table A.1 "parameters of the transfer functions") is the product
of four analog sections, s = j 2 pi f, w_i = 2 pi f_i:

* band limiting, high pass  Hh = s^2 / (s^2 + w1 s / Q1 + w1^2)          f1 = 0.4 Hz,  Q1 = 1/sqrt(2)
* band limiting, low pass   Hl = w2^2 / (s^2 + w2 s / Q2 + w2^2)        f2 = 100 Hz,  Q2 = 1/sqrt(2)
* acceleration-velocity     Ht = (1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2) f3 = f4 = 12.5 Hz, Q4 = 0.63
  transition
* upward step               Hs = (s^2 + w5 s/Q5 + w5^2) / (s^2 + w6 s/Q6 + w6^2)
                                                                          f5 = 2.37 Hz, Q5 = 0.91,
                                                                          f6 = 3.35 Hz, Q6 = 0.91

The same parameters are tabulated by Rimell & Mansfield, "Design of digital filters for
frequency weightings (A and B) required for risk assessments of workers exposed to vibration",
Industrial Health 45 (2007) 512-519, Table 1. Note f6 = 3.35 Hz, not f5: with f5 = f6 the
upward step would be 1 at every frequency and Wk would miss the standard's 4-8 Hz rise.
tests/plant_sim/test_comfort.py checks |Wk| against the weighting factors of ISO 2631-1:1997
Table 3 (principal weightings, Wk column).

The digital filter is the bilinear transform of each section at the sample rate, with each
section's characteristic frequencies prewarped (their gain and Q land where the analog ones
are); the low-pass section is left out when f2 is above 0.45 of the sample rate (it would
fold over Nyquist; below 100 Hz it changes |Wk| by less than 1 %).

Bands: the unweighted acceleration through Butterworth filters (4th order low pass at 3 Hz;
4th order band passes 3-7, 7-15 and 15-50 Hz), so sigma_a_0_3hz^2 + ... + sigma_a_15_50hz^2
is close to sigma_a^2 when the acceleration has little power above 50 Hz (the edges overlap a
little). A band whose upper edge is at or above 0.45 of the sample rate is NaN.

`ComfortSums` keeps the filter states and the running sums of squares, so a run fed in
chunks (the batch simulator) gives the same figures as the whole series at once.
"""

from __future__ import annotations

import math

import numpy as np

# ISO 2631-1:1997 Annex A, Table A.1, the Wk row (Hz and quality factors)
WK_PARAMETERS = {"f1": 0.4, "q1": 1.0 / math.sqrt(2.0), "f2": 100.0, "q2": 1.0 / math.sqrt(2.0),
                 "f3": 12.5, "f4": 12.5, "q4": 0.63, "f5": 2.37, "q5": 0.91, "f6": 3.35, "q6": 0.91}
# (name, low edge Hz, high edge Hz) of the band split of the unweighted sprung acceleration
BANDS = (("sigma_a_0_3hz", 0.0, 3.0), ("sigma_a_3_7hz", 3.0, 7.0), ("sigma_a_7_15hz", 7.0, 15.0),
         ("sigma_a_15_50hz", 15.0, 50.0))
BAND_NAMES = tuple(b[0] for b in BANDS)
COMFORT_NAMES = ("sigma_a_wk",) + BAND_NAMES
_NYQUIST_USE = 0.45       # fraction of the sample rate up to which a section or band is kept


def wk_analog(f_hz) -> np.ndarray:
    """The standard's Wk(j 2 pi f), complex, for frequencies in Hz (the analog definition)."""
    p = WK_PARAMETERS
    s = 2j * np.pi * np.asarray(f_hz, dtype=float)
    w = {k: 2.0 * np.pi * p[k] for k in ("f1", "f2", "f3", "f4", "f5", "f6")}
    hh = s * s / (s * s + w["f1"] * s / p["q1"] + w["f1"] ** 2)
    hl = w["f2"] ** 2 / (s * s + w["f2"] * s / p["q2"] + w["f2"] ** 2)
    ht = (1.0 + s / w["f3"]) / (1.0 + s / (p["q4"] * w["f4"]) + (s / w["f4"]) ** 2)
    hs = (s * s + w["f5"] * s / p["q5"] + w["f5"] ** 2) / (s * s + w["f6"] * s / p["q6"] + w["f6"] ** 2)
    return hh * hl * ht * hs


def _warp(f_hz: float, fs: float) -> float:
    """The analog rad/s that the bilinear transform at fs maps onto f_hz."""
    return 2.0 * fs * math.tan(math.pi * f_hz / fs)


def _signal():
    """scipy.signal, imported on first use rather than with this module: it takes about a
    second to import, and every command-line start and plant process imports this module
    through plant_sim.metrics whether or not it filters anything."""
    from scipy import signal

    return signal


def wk_sos(fs_hz: float) -> np.ndarray:
    """Second-order sections of the digital Wk at sample rate fs_hz (module docstring)."""
    p = WK_PARAMETERS
    w = {k: _warp(p[k], fs_hz) for k in ("f1", "f2", "f3", "f4", "f5", "f6")}
    # analog sections as (b, a) in descending powers of s, each of order 2
    sections = [([1.0, 0.0, 0.0], [1.0, w["f1"] / p["q1"], w["f1"] ** 2]),
                ([0.0, 1.0 / w["f3"], 1.0], [1.0 / w["f4"] ** 2, 1.0 / (p["q4"] * w["f4"]), 1.0]),
                ([1.0, w["f5"] / p["q5"], w["f5"] ** 2], [1.0, w["f6"] / p["q6"], w["f6"] ** 2])]
    if p["f2"] < _NYQUIST_USE * fs_hz:
        sections.insert(1, ([0.0, 0.0, w["f2"] ** 2], [1.0, w["f2"] / p["q2"], w["f2"] ** 2]))
    sos = []
    signal = _signal()
    for b, a in sections:
        bd, ad = signal.bilinear(b, a, fs_hz)
        bd = np.concatenate([np.zeros(3 - len(bd)), bd]) if len(bd) < 3 else bd
        sos.append(np.concatenate([bd / ad[0], ad / ad[0]]))
    return np.array(sos)


def band_sos(lo_hz: float, hi_hz: float, fs_hz: float) -> np.ndarray | None:
    """Butterworth sections of one band (4th order), None when the band does not fit fs_hz."""
    if hi_hz >= _NYQUIST_USE * fs_hz:
        return None
    signal = _signal()
    if lo_hz <= 0.0:
        return signal.butter(4, hi_hz, btype="lowpass", fs=fs_hz, output="sos")
    return signal.butter(2, [lo_hz, hi_hz], btype="bandpass", fs=fs_hz, output="sos")


def sos_gain(sos: np.ndarray, f_hz, fs_hz: float) -> np.ndarray:
    """|H(e^{j 2 pi f / fs})| of sections sos at frequencies f_hz."""
    _, h = _signal().sosfreqz(sos, worN=np.asarray(f_hz, dtype=float), fs=fs_hz)
    return np.abs(h)


class ComfortSums:
    """Filter states and running sums of squares of the Wk-weighted and band-filtered sprung
    acceleration, for arrays of shape `shape` (samples along the last axis of what is added)."""

    def __init__(self, dt_s: float, shape=()):
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s = {dt_s!r}: expected a finite sample period > 0 s")
        fs = 1.0 / dt_s
        self.shape = tuple(np.shape(np.zeros(shape)))
        self._filters: list[tuple[str, np.ndarray | None]] = [("sigma_a_wk", wk_sos(fs))]
        self._filters += [(name, band_sos(lo, hi, fs)) for name, lo, hi in BANDS]
        self._zi = {name: (None if sos is None else np.zeros((sos.shape[0], *self.shape, 2)))
                    for name, sos in self._filters}
        self.sq = {name: np.zeros(self.shape) for name in COMFORT_NAMES}
        self._sosfilt = _signal().sosfilt

    def add_series(self, acc) -> None:
        a = np.asarray(acc, dtype=float)
        for name, sos in self._filters:
            if sos is None:
                continue
            y, self._zi[name] = self._sosfilt(sos, a, axis=-1, zi=self._zi[name])
            self.sq[name] = self.sq[name] + (y * y).sum(-1)

    def sigmas(self, n: int) -> dict[str, np.ndarray]:
        """RMS of each filtered signal over n samples (NaN for a band the rate cannot hold)."""
        out = {}
        for name, sos in self._filters:
            out[name] = (np.sqrt(self.sq[name] / n) if sos is not None
                         else np.full(self.shape, np.nan))
        return out
