"""`eha reproduce --json OUT`: the paper's Table 2 (C road, 20 m/s, 10 s, before and after the
optimisation) and its 2 Hz / 30 mm bench test, simulated and set side by side with the
paper's values and our relative differences, for the paper's literal switching rule (the
headline) and for our corrected policies; plus PNG analogues of Figures 9-11 and 13-14.

JSON layout (kept stable): {"table2": {"before": {...}, "after": {...}, "change_pct": {"sigma_a",
"sigma_fd", "sigma_preg", "eta"}}, "bench": {"before", "after", "change_pct"}} for the
headline policy, and beside them "paper", "comparison" (differences, targets met), "policies"
(the same blocks for every policy) and the parameter sets used. "table2" also carries
"reading" (this run's reading of the paper's unstated choices, tools.paper.table2), "readings" (every
reading of the committed search with its four changes) and "feasibility" (per figure the
readings that reach it, or the optimiser's best and its box); docs/table2.md explains them.
"bench" carries the same three for the bench test's readings (tools.paper.bench_test,
docs/bench-test.md): "reading", "readings" and "feasibility" (sigma_a, sigma_preg and both).

eta is reported in percent here, as the paper prints it (simulate_batch gives the ratio): it
is the paper's eq (22) definition. Each before/after row also carries the figures added beside
the paper's (plant_sim.metrics: the ISO 2631-1 Wk-weighted sigma_a_wk, the band split of
sigma_a, the harvested energy and the energy that reached the bank and battery, J, and the real
efficiency eta_actual_damper, in percent like eta); change_pct adds sigma_a_wk and
harvested_energy_j to the paper's four."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from plant_sim.comfort import COMFORT_NAMES
from plant_sim.metrics import ENERGY_NAMES
from plant_sim.params import ParamSet
from tools.executor import POLICIES, Evaluation, Executor, RoadSpec, require_converged
from tools.paper.published import (
    ABS_TOLERANCE_PCT,
    BENCH_KEYS,
    CHANGE_TOLERANCE_PCT,
    KEYS,
    PAPER_BENCH,
    PAPER_TABLE2,
    UNITS,
    bench_road,
    table2_road,
)

HEADLINE_POLICY = "paper_rule_literal"
# the figures each row carries beside the paper's (plant_sim.metrics), and those change_pct adds
ADDED_KEYS = COMFORT_NAMES + ENERGY_NAMES
CHANGE_KEYS = KEYS + ("sigma_a_wk", "harvested_energy_j")


def _row(m: dict[str, np.ndarray], i: int, eta_definition: str = "eq22") -> dict[str, float]:
    row = {k: float(m[k][i]) for k in KEYS}
    row["eta"] = 100.0 * float(m[f"eta.{eta_definition}"][i])
    for k in ADDED_KEYS:
        row[k] = float(m[k][i]) * (100.0 if k == "eta_actual_damper" else 1.0)
    return row


def change_pct(before: dict[str, float], after: dict[str, float], keys=CHANGE_KEYS) -> dict[str, float]:
    return {k: 100.0 * (after[k] / before[k] - 1.0) if before[k] != 0 else float("nan") for k in keys}


def simulate_pair(ex: Executor, before: ParamSet, after: ParamSet, road: RoadSpec, policy: str,
                  keep_series: bool = False,
                  eta_definition: str = "eq22") -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Before and after in ONE batch on one road: their block, and the raw arrays."""
    m = ex.evaluate([before, after], Evaluation(road=road, policy=policy, dt_s=road.dt_s, keep_series=keep_series))
    require_converged(m, [before.source, after.source], f"{road.describe()}, policy {policy}")
    b, a = _row(m, 0, eta_definition), _row(m, 1, eta_definition)
    block = {"before": b, "after": a, "change_pct": change_pct(b, a)}
    return block, m


def compare(table2: dict[str, Any], bench: dict[str, Any]) -> dict[str, Any]:
    """Our numbers against the paper's: relative differences, signs, and the section 4 targets."""
    abs_diff = {when: {k: 100.0 * (table2[when][k] / PAPER_TABLE2[when][k] - 1.0) for k in KEYS}
                for when in ("before", "after")}
    ch = {k: 100.0 * (table2["change_pct"][k] / PAPER_TABLE2["change_pct"][k] - 1.0) for k in KEYS}
    sign = {k: bool(np.sign(table2["change_pct"][k]) == np.sign(PAPER_TABLE2["change_pct"][k])) for k in KEYS}
    bch = {k: 100.0 * (bench["change_pct"][k] / PAPER_BENCH["change_pct"][k] - 1.0) for k in BENCH_KEYS}
    bsign = {k: bool(np.sign(bench["change_pct"][k]) == np.sign(PAPER_BENCH["change_pct"][k])) for k in BENCH_KEYS}
    met = {
        "table2_signs": all(sign.values()),
        "table2_changes_within_30pct": all(sign[k] and abs(ch[k]) <= CHANGE_TOLERANCE_PCT for k in KEYS),
        "table2_absolute_within_25pct": all(abs(abs_diff[w][k]) <= ABS_TOLERANCE_PCT
                                            for w in abs_diff for k in KEYS),
        "bench_signs": all(bsign.values()),
        "bench_changes_within_30pct": all(bsign[k] and abs(bch[k]) <= CHANGE_TOLERANCE_PCT for k in BENCH_KEYS),
    }
    return {"table2_absolute_diff_pct": abs_diff, "table2_change_vs_paper_pct": ch, "table2_sign_match": sign,
            "bench_change_vs_paper_pct": bch, "bench_sign_match": bsign, "targets_met": met,
            "tolerances_pct": {"absolute": ABS_TOLERANCE_PCT, "change": CHANGE_TOLERANCE_PCT}}


def reproduce(ex: Executor, before: ParamSet, after: ParamSet, *, policies=POLICIES,
              t2_road: RoadSpec | None = None, b_road: RoadSpec | None = None,
              plots_dir: Path | None = None, progress=lambda _m: None, headline_policy: str = HEADLINE_POLICY,
              eta_definition: str = "eq22", reading: dict[str, Any] | None = None,
              search: dict[str, Any] | None = None, bench_reading=None,
              bench_search: dict[str, Any] | None = None) -> dict[str, Any]:
    """Table 2 and the bench test for every policy; `headline_policy` (the reading of the control
    law) and `eta_definition` (plant_sim.metrics.ETA_READINGS) are the headline's readings,
    `reading` describes the whole reading of this run and `search` is the committed Table 2
    search (tools.paper.table2.load_search) whose readings and feasibility the report carries.
    `bench_reading` (tools.paper.bench_test.BenchReading, default today's) is the rig the bench test
    runs on, and `bench_search` the committed bench search (tools.paper.bench_test.load_search)."""
    from tools.paper.bench_test import BenchReading, bench_pair

    t2_road = t2_road or table2_road()
    bench_reading = bench_reading or BenchReading()
    b_road = b_road or bench_road()
    b_duration = b_road.duration_s
    b_road = bench_reading.road(b_duration, b_road.dt_s)
    if headline_policy not in policies:
        policies = (headline_policy, *policies)
    per_policy: dict[str, Any] = {}
    series: dict[str, dict[str, np.ndarray]] = {}
    for policy in policies:
        keep = plots_dir is not None and policy == headline_policy
        progress(f"policy {policy}: Table 2 road")
        t2, t2_m = simulate_pair(ex, before, after, t2_road, policy, keep, eta_definition)
        progress(f"policy {policy}: bench sine")
        bench, b_m = bench_pair(ex, before, after, bench_reading, policy, duration_s=b_duration, dt_s=b_road.dt_s,
                                keep_series=keep, eta_definition=eta_definition)
        if all(k in b_m for k in ADDED_KEYS):
            # today's rig is the batch simulator's own run: its comfort and energy figures beside
            # the paper's (another reading measures the paper's figures only)
            b, a = _row(b_m, 0, eta_definition), _row(b_m, 1, eta_definition)
            bench = {"before": b, "after": a, "change_pct": change_pct(b, a)}
        per_policy[policy] = {"table2": t2, "bench": bench, "comparison": compare(t2, bench)}
        if keep:
            series = {"table2": t2_m, "bench": b_m}
    head = per_policy[headline_policy]
    table2 = dict(head["table2"])
    if reading is not None:
        table2["reading"] = reading
    if search is not None:
        from tools.paper.table2 import readings_summary

        table2["readings"] = readings_summary(search)
        table2["feasibility"] = search["feasibility"]
    bench = dict(head["bench"])
    bench["reading"] = dataclasses.asdict(bench_reading)
    if bench_search is not None:
        from tools.paper.bench_test import readings_summary as bench_readings

        bench["readings"] = bench_readings(bench_search)
        bench["feasibility"] = bench_search["feasibility"]
    report: dict[str, Any] = {
        "table2": table2,
        "bench": bench,
        "headline_policy": headline_policy,
        "paper": {"table2": PAPER_TABLE2, "bench": PAPER_BENCH},
        "comparison": head["comparison"],
        "policies": per_policy,
        "params": {"before": {"source": before.source, "hash": before.hash},
                   "after": {"source": after.source, "hash": after.hash}},
        "roads": {"table2": t2_road.describe(), "bench": b_road.describe()},
        "units": UNITS,
    }
    if plots_dir is not None:
        report["figures"] = write_figures(plots_dir, series, t2_road, b_road)
    return report


def _series(m: dict[str, np.ndarray], *names: str) -> np.ndarray:
    for n in names:
        if f"series.{n}" in m:
            return m[f"series.{n}"]
    raise KeyError(f"simulate_batch series has none of {names}; it has "
                   f"{sorted(k[7:] for k in m if k.startswith('series.'))}")


def write_figures(out: Path, series: dict[str, dict[str, np.ndarray]], t2_road: RoadSpec,
                  b_road: RoadSpec) -> list[str]:
    from tools.outputs.plots import before_after_series

    written = []
    specs = [
        ("table2", "fig09_sprung_acceleration.png", ("sprung_acc_m_s2",), "Figure 9 analogue: sprung mass acceleration",
         "x2'' (m/s^2)", "m/s^2"),
        ("table2", "fig10_tyre_dynamic_load.png", ("tyre_dynamic_force_n",), "Figure 10 analogue: tyre dynamic load",
         "kt (x1 - z) (N)", "N"),
        ("table2", "fig11_regen_power.png", ("regen_power_w",), "Figure 11 analogue: regenerated power",
         "P_reg (W)", "W"),
        ("bench", "fig13_bench_sprung_acceleration.png", ("sprung_acc_m_s2",),
         "Figure 13 analogue: bench 2 Hz / 30 mm, sprung mass acceleration", "x2'' (m/s^2)", "m/s^2"),
        ("bench", "fig14_bench_regen_power.png", ("regen_power_w",),
         "Figure 14 analogue: bench 2 Hz / 30 mm, regenerated power", "P_reg (W)", "W"),
    ]
    for which, fname, names, title, ylabel, unit in specs:
        m = series[which]
        y = _series(m, *names)
        road = t2_road if which == "table2" else b_road
        t = np.arange(y.shape[1]) * road.dt_s
        window = None if which == "table2" else (road.duration_s - 2.0, road.duration_s)
        before_after_series(out / fname, t, y[0], y[1], title=title, ylabel=ylabel, rms_unit=unit, window_s=window)
        written.append(str(out / fname))
    return written


