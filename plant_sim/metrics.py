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

Added beside the paper's set (none of the above changes):
* sigma_a_wk: RMS of x2'' weighted by ISO 2631-1's Wk (plant_sim.comfort), m/s^2: ride comfort
  as the field measures it (the human body is most sensitive between 4 and 8 Hz).
* sigma_a_0_3hz, sigma_a_3_7hz, sigma_a_7_15hz, sigma_a_15_50hz: RMS of x2'' in each band
  (plant_sim.comfort.BANDS), m/s^2.
* harvested_energy_j: the paper's regenerated energy, the integral of P_reg = I^2 R0, J.
* bank_energy_j: the energy that reached the supercap bank's capacitance over the run (net:
  it falls while MOSFET B discharges the bank), J; battery_energy_j: the charge that reached
  the battery times its open-circuit voltage, J. NaN where the caller had no storage record.
* eta_actual_damper: the real efficiency, the "actual_damper" reading below (harvested energy
  over what the damper dissipated); eta stays the paper's eq (22) definition.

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

from plant_sim.comfort import COMFORT_NAMES, ComfortSums
from plant_sim.eha import PlantCoefficients, electrical_damping
from plant_sim.params import GRAVITY_M_S2

PAPER_METRIC_NAMES = ("sigma_a", "sigma_fd", "sigma_preg", "eta", "xi", "g3_margin_n")
ENERGY_NAMES = ("harvested_energy_j", "bank_energy_j", "battery_energy_j", "eta_actual_damper")
METRIC_NAMES = PAPER_METRIC_NAMES + COMFORT_NAMES + ENERGY_NAMES
ETA_READINGS = ("eq22", "eq22_rms", "passive_damper", "actual_damper")


@dataclass(frozen=True)
class Metrics:
    sigma_a: float | np.ndarray
    sigma_fd: float | np.ndarray
    sigma_preg: float | np.ndarray
    eta: float | np.ndarray
    xi: float | np.ndarray
    g3_margin_n: float | np.ndarray
    sigma_a_wk: float | np.ndarray = np.nan
    sigma_a_0_3hz: float | np.ndarray = np.nan
    sigma_a_3_7hz: float | np.ndarray = np.nan
    sigma_a_7_15hz: float | np.ndarray = np.nan
    sigma_a_15_50hz: float | np.ndarray = np.nan
    harvested_energy_j: float | np.ndarray = np.nan
    bank_energy_j: float | np.ndarray = np.nan
    battery_energy_j: float | np.ndarray = np.nan
    eta_actual_damper: float | np.ndarray = np.nan

    def as_dict(self, index: int | None = None) -> dict[str, float]:
        """Plain floats (of one parameter set when index is given)."""
        out = {}
        for name in METRIC_NAMES:
            v = np.asarray(getattr(self, name))
            out[name] = float(v if index is None else v[index])
        return out


class MetricSums:
    """Running sums over the samples (the batch simulator keeps these instead of series), and
    the comfort filters' states (plant_sim.comfort.ComfortSums); dt_s is the sample period."""

    def __init__(self, shape=(), dt_s: float = 1e-3):
        z = lambda: np.zeros(shape)  # noqa: E731
        self.n = 0
        self.dt_s = float(dt_s)
        self.acc2, self.fd2, self.preg2, self.preg = z(), z(), z(), z()
        self.v2, self.v3 = z(), z()
        self.v4, self.pdiss = z(), z()
        self.rod_force_given = True   # every sample so far came with its rod force
        self.comfort = ComfortSums(self.dt_s, shape)
        self.bank_j, self.battery_j = z() * np.nan, z() * np.nan   # NaN until add_storage

    def add_storage(self, bank_j, battery_j) -> None:
        """Energy that reached the bank's capacitance and the battery (open-circuit voltage
        times charge) over the samples added, J (see the module docstring)."""
        self.bank_j = np.where(np.isnan(self.bank_j), 0.0, self.bank_j) + bank_j
        self.battery_j = np.where(np.isnan(self.battery_j), 0.0, self.battery_j) + battery_j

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
        self.comfort.add_series(a)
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
                       g3_margin_n=g / 3.0 - sigma_fd, **self.comfort.sigmas(n),
                       harvested_energy_j=self.preg * self.dt_s, bank_energy_j=self.bank_j,
                       battery_energy_j=self.battery_j,
                       eta_actual_damper=self.eta_readings(co)["actual_damper"])


def metrics_from_series(co: PlantCoefficients, sprung_acc, tyre_force, regen_power, susp_velocity, *,
                        rod_force=None, dt_s: float = 1e-3, bank_energy_j=None, battery_energy_j=None) -> Metrics:
    """Metrics of recorded series (one run: 1-D arrays; several: samples on the last axis),
    sampled every dt_s; rod_force (the EHA's rod force, cs excluded) gives the real efficiency,
    bank_energy_j and battery_energy_j the storage figures (NaN without them)."""
    s = MetricSums(np.shape(np.asarray(sprung_acc))[:-1], dt_s)
    s.add_series(sprung_acc, tyre_force, regen_power, susp_velocity, rod_force)
    if bank_energy_j is not None or battery_energy_j is not None:
        s.add_storage(np.nan if bank_energy_j is None else bank_energy_j,
                      np.nan if battery_energy_j is None else battery_energy_j)
    return s.metrics(co)
