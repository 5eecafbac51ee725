"""Where the model and the measurement disagree: the gap (NRMSE), the noise floor, binned and
spectral residual diagnostics, per-segment harmonics, and each effect's signature (step 2)."""

from __future__ import annotations

import math

import numpy as np

from tools.discrepancy.model import Fit, _dead_band_from_current
from tools.discrepancy.record import Record, Segment


def nrmse(measured: np.ndarray, model: np.ndarray) -> float:
    sd = float(np.std(measured))
    return float(np.sqrt(np.mean((measured - model) ** 2)) / sd) if sd > 0 else float("nan")


def noise_floor(resid: np.ndarray) -> float:
    """White-noise RMS from second differences (smooth model error cancels in them)."""
    d2 = resid[2:] - 2 * resid[1:-1] + resid[:-2]
    return float(np.sqrt(np.mean(d2 ** 2) / 6.0))


def robust_noise_floor(resid: np.ndarray) -> float:
    """The same from the median absolute second difference (0.6745 sigma for Gaussian noise):
    the few sharp steps of a structured residual (a reversal through a gap) do not inflate it."""
    d2 = resid[2:] - 2 * resid[1:-1] + resid[:-2]
    return float(np.median(np.abs(d2)) / 0.6745 / np.sqrt(6.0))


def _binned(key: np.ndarray, resid: np.ndarray, bins: int = 12) -> tuple[list[float], list[float | None]]:
    edges = np.linspace(float(key.min()), float(key.max()), bins + 1)
    idx = np.clip(np.digitize(key, edges) - 1, 0, bins - 1)
    centres, means = [], []
    for b in range(bins):
        sel = idx == b
        centres.append(float(0.5 * (edges[b] + edges[b + 1])))
        means.append(float(resid[sel].mean()) if sel.sum() >= 5 else None)
    return centres, means


def residual_diagnostics(rec: Record, resid: np.ndarray) -> dict:
    rms = float(np.sqrt(np.mean(resid ** 2)))
    floor = noise_floor(resid)
    r0 = resid - resid.mean()
    lag1 = float(np.sum(r0[1:] * r0[:-1]) / max(np.sum(r0 * r0), 1e-300))
    vc, vm = _binned(rec.v, resid)
    ac, am = _binned(rec.a, resid)
    rising = rec.v > 0
    xc, xr = _binned(rec.x[rising], resid[rising]) if rising.sum() > 20 else ([], [])
    xcf, xf = _binned(rec.x[~rising], resid[~rising]) if (~rising).sum() > 20 else ([], [])
    dt = float(np.mean(np.diff(rec.t)))
    spec = np.abs(np.fft.rfft(resid)) * 2.0 / len(resid)
    freqs = np.fft.rfftfreq(len(resid), dt)
    order = np.argsort(spec[1:])[::-1][:6] + 1
    # residual structure in time: RMS per half second (a drift, a transient, one bad segment)
    win = max(1, int(round(0.5 / dt)))
    starts = list(range(0, len(resid), win))
    return {
        "rms_vs_time": {"window_s": win * dt, "start_s": [float(rec.t[i]) for i in starts],
                        "rms_n": [float(np.sqrt(np.mean(resid[i:i + win] ** 2))) for i in starts]},
        "rms_n": rms,
        "noise_floor_n": floor,
        "structured_fraction": max(0.0, 1.0 - floor ** 2 / rms ** 2) if rms > 0 else 0.0,
        "mean_n": float(resid.mean()),
        "lag1_autocorrelation": lag1,
        "vs_velocity": {"bin_centres_m_s": vc, "mean_n": vm},
        "vs_acceleration": {"bin_centres_m_s2": ac, "mean_n": am},
        "vs_displacement_loop": {"rising": {"bin_centres_m": xc, "mean_n": xr},
                                 "falling": {"bin_centres_m": xcf, "mean_n": xf}},
        "spectrum_peaks": [{"frequency_hz": float(freqs[k]), "amplitude_n": float(spec[k])} for k in order],
    }


def segment_harmonics(rec: Record, s: Segment, resid: np.ndarray, n_harm: int = 5) -> list[float]:
    """Amplitude (N) of the residual's mean and its first harmonics of the segment frequency."""
    if s.frequency_hz <= 0:
        return [float(resid[s.start:s.stop].mean())]
    tt = rec.t[s.start:s.stop]
    w = 2 * np.pi * s.frequency_hz
    cols = [np.ones_like(tt)]
    for k in range(1, n_harm + 1):
        cols += [np.sin(k * w * tt), np.cos(k * w * tt)]
    coef, *_ = np.linalg.lstsq(np.column_stack(cols), resid[s.start:s.stop], rcond=None)
    return [float(coef[0])] + [float(math.hypot(coef[2 * k - 1], coef[2 * k])) for k in range(1, n_harm + 1)]


def signature(rec: Record, name: str, resid: np.ndarray) -> dict[str, float]:
    """What in the nominal residual points at this effect (cheap, physically worded)."""
    vmax = float(np.max(np.abs(rec.v)))
    slow = np.abs(rec.v) < vmax / 3
    if name in ("coulomb_friction", "rectifier_drop"):
        up, down = slow & (rec.v > 0), slow & (rec.v < 0)
        step = float(resid[up].mean() - resid[down].mean()) if up.any() and down.any() else 0.0
        out = {"residual_step_across_v0_n": step}
        if name == "rectifier_drop" and rec.current is not None:
            out["current_dead_band_m_s"] = _dead_band_from_current(rec)
        return out
    if name == "rotor_inertia":
        ks_seg, w2 = [], []
        for s in rec.segments:
            sl = slice(s.start, s.stop)
            if s.frequency_hz <= 0:
                continue
            m = np.column_stack([rec.x[sl], rec.v[sl], rec.v[sl] * np.abs(rec.v[sl])])
            ks_seg.append(float(np.linalg.lstsq(m, rec.f[sl], rcond=None)[0][0]))
            w2.append((2 * np.pi * s.frequency_hz) ** 2)
        slope = float(np.polyfit(w2, ks_seg, 1)[0]) if len(set(np.round(w2, 3))) > 1 else 0.0
        return {"apparent_stiffness_vs_omega2_slope_kg": slope}
    if name == "force_offset":
        return {"residual_mean_n": float(resid.mean())}
    if name in ("sensor_delay", "oil_compressibility"):
        return {"residual_correlation_with_acceleration": float(np.corrcoef(resid, rec.a)[0, 1])}
    if name == "backlash":
        return {"residual_mean_while_slow_n": float(np.mean(resid[slow] * np.sign(rec.v[slow])))}
    return {}


def nominal_ci(rec: Record, fit: Fit) -> dict[str, list[float]]:
    mat = fit.columns
    resid = rec.f - fit.pred
    sigma2 = float(resid @ resid / max(rec.n - mat.shape[1], 1))
    cov = sigma2 * np.linalg.pinv(mat.T @ mat)
    std = np.sqrt(np.diag(cov))
    names = {"ks": "ks_n_per_m", "c": "c_n_s_per_m", "C2": "c2_n_s2_per_m2"}
    return {names[n]: [fit.coef[n] - 1.96 * std[i], fit.coef[n] + 1.96 * std[i]] for i, n in enumerate(fit.names)}
