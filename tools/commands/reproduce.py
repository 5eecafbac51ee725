"""`eha reproduce --json OUT`: Table 2 and the 2 Hz / 30 mm bench test side by side with the
paper's (tools.paper.reproduce does the work, tools.paper.published holds the published figures)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from eha_common.errors import InputError
from eha_common.fileio import write_json_atomic
from plant_sim.metrics import ETA_READINGS
from plant_sim.params import load_params
from tools.cliargs import add_executor_arguments, check_executor_args, executor_from_args, positive_float
from tools.executor import POLICIES
from tools.paper.bench_test import ACCELEROMETER_BANDS, CONTROLS, EXCITATIONS, WINDOWS, BenchReading, sprung_mass_arg
from tools.paper.bench_test import SEARCH_FILE as BENCH_SEARCH_FILE
from tools.paper.bench_test import load_search as load_bench_search
from tools.paper.published import BENCH_KEYS, KEYS, PAPER_BENCH, PAPER_TABLE2, UNITS, bench_road, table2_road
from tools.paper.reproduce import HEADLINE_POLICY, reproduce
from tools.paper.table2 import CONTROL_LAWS, ROAD_INTENSITY, ROAD_SPECTRUM, SEARCH_FILE, load_search


def print_report(r: dict[str, Any], stream=sys.stdout) -> None:
    p = PAPER_TABLE2
    print(f"before: {r['params']['before']['source']}   after: {r['params']['after']['source']}", file=stream)
    print(f"Table 2 ({r['roads']['table2']}), headline policy {r['headline_policy']}:", file=stream)
    print(f"  {'':11s} {'before':>9s} {'paper':>9s} {'diff%':>7s} | {'after':>9s} {'paper':>9s} {'diff%':>7s} | "
          f"{'change%':>8s} {'paper':>8s} {'vs%':>7s}", file=stream)
    c = r["comparison"]
    for k in KEYS:
        t = r["table2"]
        print(f"  {k + ' ' + UNITS[k]:11s} {t['before'][k]:9.4g} {p['before'][k]:9.4g} "
              f"{c['table2_absolute_diff_pct']['before'][k]:+7.1f} | {t['after'][k]:9.4g} {p['after'][k]:9.4g} "
              f"{c['table2_absolute_diff_pct']['after'][k]:+7.1f} | {t['change_pct'][k]:+8.2f} "
              f"{p['change_pct'][k]:+8.2f} {c['table2_change_vs_paper_pct'][k]:+7.1f}", file=stream)
    b = r["bench"]
    print(f"Bench ({r['roads']['bench']}):", file=stream)
    for k in BENCH_KEYS:
        print(f"  {k + ' ' + UNITS[k]:11s} {b['before'][k]:9.4g} -> {b['after'][k]:9.4g}  change "
              f"{b['change_pct'][k]:+7.2f} %  paper {PAPER_BENCH['change_pct'][k]:+7.2f} %  "
              f"vs {c['bench_change_vs_paper_pct'][k]:+7.1f} %", file=stream)
    print(f"  targets met: {', '.join(f'{k}={v}' for k, v in c['targets_met'].items())}", file=stream)
    if "feasibility" in r["table2"]:
        print(f"Table 2 under the paper's readings ({len(r['table2']['readings'])} searched, docs/table2.md):",
              file=stream)
        for k, f in r["table2"]["feasibility"].items():
            if "reached_by" in f:
                print(f"  {k:11s} within 30 % of {f['paper_change_pct']:+.2f} % under {len(f['reached_by'])} "
                      f"reading(s), e.g. {f['reached_by'][0]}", file=stream)
            else:
                b = f["best"]
                print(f"  {k:11s} no reading within 30 %; best {b['best_change_pct']:+.2f} % (paper "
                      f"{f['paper_change_pct']:+.2f} %) under {b['reading']}, optimised over {len(f['box'])} "
                      f"parameters", file=stream)
    if "feasibility" in r["bench"]:
        print(f"Bench test under its readings ({len(r['bench']['readings'])} searched, docs/bench-test.md):",
              file=stream)
        for k, f in r["bench"]["feasibility"].items():
            if "reached_by" in f:
                print(f"  {k:11s} within 30 % under {len(f['reached_by'])} reading(s), e.g. {f['reached_by'][0]}",
                      file=stream)
            else:
                b = f["best"]
                print(f"  {k:11s} no reading within 30 %; best {b['best_distance_pct']:.1f} % from the paper under "
                      f"{b['reading']}, optimised over {len(f['box'])} parameters", file=stream)
    print("All policies (change % before -> after; Table 2 | bench):", file=stream)
    for pol, blk in r["policies"].items():
        t, bb = blk["table2"], blk["bench"]
        print(f"  {pol:20s} " + " ".join(f"{k} {t['change_pct'][k]:+6.1f}" for k in KEYS)
              + " | " + " ".join(f"{k} {bb['change_pct'][k]:+6.1f}" for k in BENCH_KEYS)
              + f"   (Preg {t['before']['sigma_preg']:.1f} -> {t['after']['sigma_preg']:.1f} W)", file=stream)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--before", default="calibrated_before",
                   help="parameter set before optimisation (name or TOML path; default calibrated_before)")
    p.add_argument("--after", default="calibrated",
                   help="parameter set after optimisation, the Table 1 optimum (default calibrated)")
    p.add_argument("--policy", action="append", choices=POLICIES, dest="policies",
                   help="policy to run (repeatable; default all; the paper's literal rule is always run)")
    p.add_argument("--duration", type=float, default=10.0, metavar="S", help="simulated time (default 10 s)")
    p.add_argument("--dt", type=float, default=1e-3, metavar="S", help="time step (default 1e-3 s)")
    p.add_argument("--road-seed", type=int, default=1)
    p.add_argument("--json", metavar="OUT", required=True, help="write the report as JSON")
    p.add_argument("--plots", metavar="DIR", help="write the Figure 9-11 and 13-14 analogues here")
    g = p.add_argument_group("readings of the paper's unstated choices (docs/table2.md#readings; defaults: today's)")
    g.add_argument("--road-convention", choices=("erratum1", "iso"), default="erratum1",
                   help="white-noise variance of eq (3): 1/dt (erratum1, default) or 1/(2 dt) (iso)")
    g.add_argument("--road-n0", type=positive_float, default=0.1, metavar="N",
                   help="reference spatial frequency n0 of eq (3), 1/m (default 0.1; 1 is eq (3) as printed)")
    g.add_argument("--road-intensity", choices=tuple(ROAD_INTENSITY), default="geometric_mean",
                   help="class C's G0: its geometric mean 256e-6 m^3 (default) or a class bound")
    g.add_argument("--road-spectrum", choices=tuple(ROAD_SPECTRUM), default="iso_cutoff",
                   help="low-frequency end of the road spectrum: the n00 = 0.011 1/m cut-off (default) or none")
    g.add_argument("--eta-definition", choices=ETA_READINGS, default="eq22",
                   help="the eta reported: eq (22) as printed (default) or another reading of it")
    g.add_argument("--headline-policy", choices=CONTROL_LAWS, default=HEADLINE_POLICY,
                   help=f"the control law of the headline (always run; default {HEADLINE_POLICY})")
    g.add_argument("--discharge-topology", choices=("set", "literal", "bypass"), default="set",
                   help="storage discharge topology of both sets (default: as the sets say)")
    g.add_argument("--table2-search", metavar="JSON", default=str(SEARCH_FILE),
                   help="the Table 2 search whose readings and feasibility the report carries "
                        "(default the committed tools/data/table2_search.json)")
    b = p.add_argument_group("readings of the bench test's unstated choices (docs/bench-test.md#readings; "
                             "defaults: today's)")
    b.add_argument("--bench-excitation", choices=EXCITATIONS, default="tyre",
                   help="where the 2 Hz sine enters: the table under the tyre (default), under the wheel with the "
                        "tyre bypassed, or at the suspension's lower mount")
    b.add_argument("--bench-sprung-mass", type=sprung_mass_arg, default="quarter_car", metavar="quarter_car|KG",
                   help="the sprung mass on the rig: the quarter car's (default) or the rig's own, in kg")
    b.add_argument("--bench-control", choices=CONTROLS, default="controller",
                   help="the control law runs (default) or the EHA holds its fixed passive resistance, before and "
                        "after")
    b.add_argument("--bench-window", choices=WINDOWS, default="whole",
                   help="the RMS over the run from its start (default) or over the same length from 5 s on")
    b.add_argument("--bench-accelerometer", choices=tuple(ACCELEROMETER_BANDS), default="none",
                   help="the accelerometer chain's band: none (the true x2'', default) or 0.5..20 Hz")
    b.add_argument("--bench-search", metavar="JSON", default=str(BENCH_SEARCH_FILE),
                   help="the bench test search whose readings and feasibility the report carries "
                        "(default the committed tools/data/bench_search.json)")
    add_executor_arguments(p)


def run(args: argparse.Namespace) -> int:
    check_executor_args(args)
    t2 = dataclasses.replace(table2_road(args.duration, args.dt, args.road_seed), convention=args.road_convention,
                             n0_per_m=args.road_n0, n00_per_m=ROAD_SPECTRUM[args.road_spectrum],
                             g0_scale=ROAD_INTENSITY[args.road_intensity])
    bb = bench_road(args.duration, args.dt)
    search = load_search(Path(args.table2_search))
    bench_search = load_bench_search(Path(args.bench_search))
    bench_reading = BenchReading(excitation=args.bench_excitation, sprung_mass=args.bench_sprung_mass,
                                 control=args.bench_control, window=args.bench_window,
                                 accelerometer=args.bench_accelerometer)
    before = load_params(args.before)
    after = load_params(args.after)
    if args.discharge_topology != "set":
        before = before.with_values(storage={"discharge_topology": args.discharge_topology})
        after = after.with_values(storage={"discharge_topology": args.discharge_topology})
    if before.storage.discharge_topology != after.storage.discharge_topology:
        raise InputError(f"--before {args.before} and --after {args.after}: discharge topologies "
                         f"{before.storage.discharge_topology} and {after.storage.discharge_topology} differ; "
                         f"expected one (--discharge-topology literal|bypass sets both)")
    reading = {"road_convention": args.road_convention, "road_n0": args.road_n0,
               "road_intensity": args.road_intensity, "road_spectrum": args.road_spectrum,
               "eta_definition": args.eta_definition, "control_law": args.headline_policy,
               "discharge_topology": after.storage.discharge_topology, "before": args.before,
               "duration_s": args.duration, "road_seed": args.road_seed}
    with executor_from_args(args) as ex:
        r = reproduce(ex, before, after, policies=tuple(args.policies or POLICIES), t2_road=t2, b_road=bb,
                      plots_dir=Path(args.plots) if args.plots else None,
                      progress=lambda m: print(f"[reproduce] {m}", file=sys.stderr, flush=True),
                      headline_policy=args.headline_policy, eta_definition=args.eta_definition,
                      reading=reading, search=search, bench_reading=bench_reading, bench_search=bench_search)
    print_report(r)
    write_json_atomic(args.json, r)
    return 0
