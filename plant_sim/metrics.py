"""Performance metrics of a run (paper Table 2 and eq (22), (29), (30)), from samples taken at
the end of every control period. One formula set, fed either by running sums (the batch
simulator, no series kept) or by recorded series (a scalar-plant or HIL record).

* sigma_a: RMS sprung-mass acceleration x2'', m/s^2.
* sigma_fd: RMS tyre dynamic load kt (x1 - z), N.
* sigma_preg: RMS regenerated power P_reg = I^2 R0 over the samples, W (eq 29).
* eta: the PAPER's energy-regeneration efficiency, eq (22): sum P_reg / sum cs (x2'-x1')^2
  with the identified cs only (erratum 11 (docs/physics.md#item-11): it is not an efficiency of any real energy
  flow; it can exceed 1). Kept as printed for reproduction.
* xi: damping ratio of eq (30), (cs + c_eq) / (2 sqrt(ks ms)), c_eq = c_e(R_passive) plus the
  pipeline. The pipeline force C2 v|v| has no constant coefficient; it enters as its
  energy-equivalent linear damping over this run, C2 sum|v|^3 / sum v^2 (the c that would
  dissipate the same energy at the same velocities). The open-circuit (MOSFET) state does not
  enter: xi is a property of the design at its passive resistance.
* g3_margin_n: G/3 - sigma_fd, N, G = (ms + mu) g (eq 30's wheel-lift constraint; >= 0 is met).

The paper's prose calls eta "the ratio between the feedback energy and the dissipated energy
of the passive suspension", which eq (22) writes with cs alone. `MetricSums.eta_readings` gives
eq (22) and three other readings of that sentence side by side (docs/table2.md#readings),
each a ratio, from the same samples:
* "eq22": eq (22) as printed (the same number as `eta`).
* "eq22_rms": sigma_Preg over the RMS of cs (x2'-x1')^2 (Table 2 prints the row as "eta sigma").
* "passive_damper": sum P_reg over what the passive suspension's whole damper would dissipate
  on the same motion, (cs + c_e(R_passive)) v^2 + C2 |v|^3.
* "actual_damper": sum P_reg over what the damper dissipated, sum (cs v^2 - F_rod v) with F_rod
  the EHA's rod force (a real efficiency, <= 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant_sim.eha import PlantCoefficients, electrical_damping
from plant_sim.params import GRAVITY_M_S2

METRIC_NAMES = ("sigma_a", "sigma_fd", "sigma_preg", "eta", "xi", "g3_margin_n")
ETA_READINGS = ("eq22", "eq22_rms", "passive_damper", "actual_damper")


@dataclass(frozen=True)
class Metrics:
    sigma_a: float | np.ndarray
    sigma_fd: float | np.ndarray
    sigma_preg: float | np.ndarray
    eta: float | np.ndarray
    xi: float | np.ndarray
    g3_margin_n: float | np.ndarray

    def as_dict(self, index: int | None = None) -> dict[str, float]:
        """Plain floats (of one parameter set when index is given)."""
        out = {}
        for name in METRIC_NAMES:
            v = np.asarray(getattr(self, name))
            out[name] = float(v if index is None else v[index])
        return out


class MetricSums:
    """Running sums over the samples (the batch simulator keeps these instead of series)."""

    def __init__(self, shape=()):
        z = lambda: np.zeros(shape)  # noqa: E731
        self.n = 0
        self.acc2, self.fd2, self.preg2, self.preg = z(), z(), z(), z()
        self.v2, self.v3 = z(), z()
        self.v4, self.pdiss = z(), z()
        self.rod_force_given = True   # every sample so far came with its rod force

    def add(self, sprung_acc, tyre_force, regen_power, susp_velocity) -> None:
        self.n += 1
        self.acc2 += sprung_acc * sprung_acc
        self.fd2 += tyre_force * tyre_force
        self.preg2 += regen_power * regen_power
        self.preg += regen_power
        v2 = susp_velocity * susp_velocity
        self.v2 += v2
        self.v3 += v2 * abs(susp_velocity)
        self.v4 += v2 * v2
        self.rod_force_given = False

    def add_series(self, sprung_acc, tyre_force, regen_power, susp_velocity, rod_force=None) -> None:
        """Whole series at once, samples along the last axis; rod_force (the EHA's rod force on
        the sprung mass, cs excluded) feeds the "actual_damper" reading of eta only."""
        a, f, p, v = (np.asarray(x, dtype=float) for x in (sprung_acc, tyre_force, regen_power, susp_velocity))
        self.n += a.shape[-1]
        self.acc2 = self.acc2 + (a * a).sum(-1)
        self.fd2 = self.fd2 + (f * f).sum(-1)
        self.preg2 = self.preg2 + (p * p).sum(-1)
        self.preg = self.preg + p.sum(-1)
        self.v2 = self.v2 + (v * v).sum(-1)
        self.v3 = self.v3 + (np.abs(v) ** 3).sum(-1)
        self.v4 = self.v4 + ((v * v) ** 2).sum(-1)
        if rod_force is not None:
            self.pdiss = self.pdiss - (np.asarray(rod_force, dtype=float) * v).sum(-1)
        else:
            self.rod_force_given = False

    def eta_readings(self, co: PlantCoefficients) -> dict[str, np.ndarray]:
        """eta under each reading of ETA_READINGS (module docstring), ratios; NaN where the
        denominator is 0 ("actual_damper" needs the rod force given to add_series)."""
        n = max(self.n, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            def ratio(num, den):
                return np.where(den > 0, num / den, np.nan)
            c_pass = co.cs + electrical_damping(co.r_passive, 1.0, co)
            return {
                "eq22": ratio(self.preg, co.cs * self.v2),
                "eq22_rms": ratio(np.sqrt(self.preg2 / n), co.cs * np.sqrt(self.v4 / n)),
                "passive_damper": ratio(self.preg, c_pass * self.v2 + co.c2 * self.v3),
                "actual_damper": (ratio(self.preg, self.pdiss + co.cs * self.v2) if self.rod_force_given
                                  else np.full(np.shape(self.preg), np.nan)),
            }

    def metrics(self, co: PlantCoefficients) -> Metrics:
        if self.n == 0:
            raise ValueError("no samples: a run needs at least one control period")
        n = self.n
        with np.errstate(divide="ignore", invalid="ignore"):
            den = co.cs * self.v2
            eta = np.where(den > 0, self.preg / den, np.nan)  # undefined without cs or motion
            c_pipe = np.where(self.v2 > 0, co.c2 * self.v3 / self.v2, 0.0)
        c_eq = electrical_damping(co.r_passive, 1.0, co) + c_pipe
        xi = (co.cs + c_eq) / (2.0 * np.sqrt(co.ks * co.ms))
        sigma_fd = np.sqrt(self.fd2 / n)
        g = (co.ms + co.mu) * GRAVITY_M_S2
        return Metrics(sigma_a=np.sqrt(self.acc2 / n), sigma_fd=sigma_fd,
                       sigma_preg=np.sqrt(self.preg2 / n), eta=eta, xi=xi,
                       g3_margin_n=g / 3.0 - sigma_fd)


def metrics_from_series(co: PlantCoefficients, sprung_acc, tyre_force, regen_power, susp_velocity) -> Metrics:
    """Metrics of recorded series (one run: 1-D arrays; several: samples on the last axis)."""
    s = MetricSums()
    s.add_series(sprung_acc, tyre_force, regen_power, susp_velocity)
    return s.metrics(co)
