"""The paper's published figures in one place: Table 2 (C road, 20 m/s, 10 s) and the bench
test (2 Hz / 30 mm sine, 10 s), the tolerances the reproduction is held to, and the two test
conditions as simulation requests. Kou et al., Energies 2018."""

from __future__ import annotations

from tools.executor import RoadSpec

KEYS = ("sigma_a", "sigma_fd", "sigma_preg", "eta")
BENCH_KEYS = ("sigma_a", "sigma_preg")  # the bench test measured only these (section 5.4)
UNITS = {"sigma_a": "m/s^2", "sigma_fd": "N", "sigma_preg": "W", "eta": "%"}


# Paper, Table 2 (eta in percent) and section 5.4 (bench test, changes only).
PAPER_TABLE2 = {
    "before": {"sigma_a": 2.1585, "sigma_fd": 802.7, "sigma_preg": 59.82, "eta": 18.68},
    "after": {"sigma_a": 1.7571, "sigma_fd": 701.5, "sigma_preg": 89.53, "eta": 27.26},
    "change_pct": {"sigma_a": -18.60, "sigma_fd": -12.61, "sigma_preg": 49.67, "eta": 45.93},
}


PAPER_BENCH = {"change_pct": {"sigma_a": -22.23, "sigma_preg": 40.51}}


# docs/physics.md#reproduction-targets: the reproduction targets.
ABS_TOLERANCE_PCT = 25.0


CHANGE_TOLERANCE_PCT = 30.0


def table2_road(duration_s: float = 10.0, dt_s: float = 1e-3, seed: int = 1) -> RoadSpec:
    return RoadSpec(kind="iso8608", duration_s=duration_s, dt_s=dt_s, road_class="C", speed_m_s=20.0, seed=seed)


def bench_road(duration_s: float = 10.0, dt_s: float = 1e-3) -> RoadSpec:
    return RoadSpec(kind="sine", duration_s=duration_s, dt_s=dt_s, amplitude_m=0.03, frequency_hz=2.0)
