"""Road excitation at the tyre: the ISO 8608 random road (paper eq (3) with erratum 1 (docs/physics.md#item-1)), a
single bump, and the bench sine.

Every road is a sampled displacement z[k] at t[k] = k dt together with a piecewise-constant
velocity zdot[k] = (z[k+1] - z[k]) / dt held over [t[k], t[k+1]). The plant integrates the
tyre deflection with that zdot, so the road it drives over is exactly the z samples: nothing
is lost between the road record and the simulated tyre.

ISO 8608 road (erratum 1 (docs/physics.md#item-1)):  z' = -2 pi n00 u z + 2 pi n0 sqrt(G0 u) w(t),
n0 = 0.1 1/m, n00 = 0.011 1/m, G0 by class, integrated with Euler-Maruyama at dt.

White-noise convention (the two readings of "unit white noise" differ by a factor 2 in power;
pick with `convention`, the default is the project's erratum 1 (docs/physics.md#item-1)):
* "erratum1" (default): w has E[w(t) w(s)] = delta(t - s), i.e. discrete samples of variance
  1/dt (what Simulink's band-limited white noise of power 1 gives, and what docs/physics.md#item-1
  prescribes). The *two-sided* PSD of z then equals ISO's Gd; the usual one-sided
  PSD is 2 Gd(n) (RMS sqrt(2) above an ISO road of the same class).
* "iso": w samples of variance 1/(2 dt); the one-sided PSD of z equals ISO 8608's
  Gd(n) = G0 (n/n0)^-2 (above the n00 cut-off).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eha_common.errors import InputError

N0_PER_M = 0.1
N00_PER_M = 0.011
# ISO 8608 geometric-mean roughness Gd(n0) per class, m^3 (each class 4x the one before).
ROAD_CLASSES_G0_M3: dict[str, float] = {c: 16e-6 * 4 ** i for i, c in enumerate("ABCDEFGH")}
CONVENTIONS = ("erratum1", "iso")


class RoadError(InputError):
    """A road definition is invalid (class, speed, duration, step)."""


@dataclass(frozen=True, eq=False)
class Road:
    """A sampled road: z_m[k] at t_s[k] = k dt_s; zdot_m_s[k] is held over [t[k], t[k+1])."""
    t_s: np.ndarray
    z_m: np.ndarray
    zdot_m_s: np.ndarray
    road_class: str
    speed_m_s: float
    seed: int | None
    dt_s: float
    kind: str = "iso8608"
    convention: str = ""

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    def index(self, t_s: float | np.ndarray) -> int | np.ndarray:
        """Sample index holding at time t (zero-order hold; clamped to the record's ends)."""
        if isinstance(t_s, float):
            # the scalar plant asks twice per period: the same IEEE operations without numpy
            return min(max(int(math.floor(t_s / self.dt_s + 1e-9)), 0), len(self.t_s) - 1)
        k = np.floor(np.asarray(t_s) / self.dt_s + 1e-9).astype(np.int64)
        k = np.clip(k, 0, len(self.t_s) - 1)
        return int(k) if k.ndim == 0 else k

    def at(self, t_s: float | np.ndarray) -> tuple:
        """(z, zdot) at time t: zero-order hold between samples; past the end it holds the last
        value (and zdot 0 there, so z stays put); before 0 it holds the first."""
        k = self.index(t_s)
        return self.z_m[k], self.zdot_m_s[k]

    def describe(self) -> dict:
        return {"kind": self.kind, "road_class": self.road_class, "speed_m_s": self.speed_m_s,
                "seed": self.seed, "dt_s": self.dt_s, "duration_s": self.duration_s,
                "convention": self.convention}


def _check_timing(duration_s: float, dt_s: float) -> int:
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0):
        raise RoadError(f"road duration_s = {duration_s!r}: expected a finite number > 0 s")
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and 0 < dt_s <= duration_s):
        raise RoadError(f"road dt_s = {dt_s!r}: expected 0 < dt_s <= duration_s = {duration_s} s")
    return int(round(duration_s / dt_s))


def _check_speed(speed_m_s: float) -> float:
    if not (isinstance(speed_m_s, (int, float)) and math.isfinite(speed_m_s) and speed_m_s >= 0):
        raise RoadError(f"road speed_m_s = {speed_m_s!r}: expected a finite number >= 0 m/s")
    return float(speed_m_s)


def _from_profile(z: np.ndarray, dt_s: float, **meta) -> Road:
    """Road from displacement samples: zdot is the forward difference, 0 on the last sample."""
    z = np.ascontiguousarray(z, dtype=float)
    zdot = np.empty_like(z)
    zdot[:-1] = np.diff(z) / dt_s
    zdot[-1] = 0.0
    t = np.arange(len(z)) * dt_s
    for a in (t, z, zdot):
        a.setflags(write=False)
    return Road(t_s=t, z_m=z, zdot_m_s=zdot, dt_s=float(dt_s), **meta)


def iso8608_road(road_class: str, speed_m_s: float, duration_s: float, dt_s: float, seed: int,
                 *, convention: str = "erratum1", n0_per_m: float = N0_PER_M, n00_per_m: float = N00_PER_M,
                 g0_scale: float = 1.0) -> Road:
    """ISO 8608 filtered-white-noise road of class A..H driven at speed_m_s (module docstring).
    Seeded with numpy's default Generator; z(0) = 0 as in the paper's Simulink start.

    The keywords are the readings of eq (3) that the paper leaves open (docs/table2.md#readings):
    n0_per_m the reference spatial frequency (1.0 is eq (3) as printed, without n0), n00_per_m
    the lower cut-off (0 is ISO's pure n^-2 spectrum, a random walk), g0_scale a factor on the
    class's geometric-mean G0 (0.5 and 2 are the class's lower and upper bounds)."""
    cls = road_class.upper() if isinstance(road_class, str) else road_class
    if cls not in ROAD_CLASSES_G0_M3:
        raise RoadError(f"road class {road_class!r}: expected one of {', '.join(ROAD_CLASSES_G0_M3)}")
    if convention not in CONVENTIONS:
        raise RoadError(f"road convention {convention!r}: expected one of {', '.join(CONVENTIONS)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise RoadError(f"road seed = {seed!r}: expected an integer >= 0")
    for name, v, lo in (("n0_per_m", n0_per_m, 0.0), ("n00_per_m", n00_per_m, None), ("g0_scale", g0_scale, 0.0)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and (v > lo if lo is not None else v >= 0)):
            raise RoadError(f"road {name} = {v!r}: expected a finite number {'> 0' if lo is not None else '>= 0'}")
    u = _check_speed(speed_m_s)
    n = _check_timing(duration_s, dt_s)
    g0 = ROAD_CLASSES_G0_M3[cls] * g0_scale
    rng = np.random.default_rng(int(seed))
    w_var = 1.0 / dt_s if convention == "erratum1" else 0.5 / dt_s
    w = rng.standard_normal(n) * math.sqrt(w_var)
    a = 2.0 * math.pi * n00_per_m * u
    b = 2.0 * math.pi * n0_per_m * math.sqrt(g0 * u)
    # Euler-Maruyama: z[k+1] = (1 - a dt) z[k] + b dt w[k], a first-order recursion done by
    # scipy's lfilter (the loop in C); a dt << 1 for any road speed of interest.
    from scipy.signal import lfilter
    z = np.zeros(n + 1)
    z[1:] = lfilter([b * dt_s], [1.0, -(1.0 - a * dt_s)], w)
    return _from_profile(z, dt_s, road_class=cls, speed_m_s=u, seed=int(seed),
                         kind="iso8608", convention=convention)


def iso8608_psd_m3(road_class: str, n_per_m: np.ndarray) -> np.ndarray:
    """ISO 8608 one-sided displacement PSD Gd(n) = G0 (n/n0)^-2, m^3."""
    return ROAD_CLASSES_G0_M3[road_class.upper()] * (np.asarray(n_per_m) / N0_PER_M) ** -2


def bump_road(height_m: float, length_m: float, speed_m_s: float, duration_s: float, dt_s: float,
              *, start_s: float = 0.5) -> Road:
    """One (1 - cos) bump of height_m over length_m, reached at start_s, driven at speed_m_s."""
    u = _check_speed(speed_m_s)
    n = _check_timing(duration_s, dt_s)
    if not (math.isfinite(height_m) and math.isfinite(length_m) and length_m > 0):
        raise RoadError(f"bump height_m = {height_m!r}, length_m = {length_m!r}: expected finite, length > 0")
    if not (math.isfinite(start_s) and start_s >= 0):
        raise RoadError(f"bump start_s = {start_s!r}: expected >= 0 s")
    t = np.arange(n + 1) * dt_s
    x = u * (t - start_s)
    inside = (x >= 0) & (x <= length_m)
    z = np.where(inside, 0.5 * height_m * (1.0 - np.cos(2.0 * math.pi * x / length_m)), 0.0)
    return _from_profile(z, dt_s, road_class="bump", speed_m_s=u, seed=None, kind="bump")


def sine_road(amplitude_m: float, frequency_hz: float, duration_s: float, dt_s: float) -> Road:
    """z = amplitude sin(2 pi f t) at the wheel: the paper's bench excitation (2 Hz, 30 mm)."""
    n = _check_timing(duration_s, dt_s)
    if not (math.isfinite(amplitude_m) and math.isfinite(frequency_hz) and frequency_hz > 0):
        raise RoadError(f"sine amplitude_m = {amplitude_m!r}, frequency_hz = {frequency_hz!r}: "
                        f"expected finite, frequency > 0 Hz")
    if frequency_hz * dt_s > 0.1:
        raise RoadError(f"sine frequency_hz = {frequency_hz}: expected <= 0.1 / dt_s = {0.1 / dt_s:g} Hz")
    t = np.arange(n + 1) * dt_s
    z = amplitude_m * np.sin(2.0 * math.pi * frequency_hz * t)
    return _from_profile(z, dt_s, road_class="sine", speed_m_s=0.0, seed=None, kind="sine")
