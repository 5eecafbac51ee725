"""`eha calibrate`: least-squares fit of the paper's undocumented values to Table 2
(tools.paper.calibrate), written as parameter sets with provenance."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from eha_common.errors import InputError
from eha_common.fileio import write_json_atomic, write_text_atomic
from plant_sim.params import dumps_params, load_params
from tools.cliargs import add_executor_arguments, check_executor_args, executor_from_args
from tools.executor import POLICIES
from tools.paper.calibrate import DEFAULT_FIT, FIT_PARAMETERS, Calibration, describe, run_calibration
from tools.paper.published import bench_road, table2_road


def print_result(r: dict[str, Any], stream=sys.stdout) -> None:
    print(f"calibration ({r['nfev']} function and {r['njev']} Jacobian evaluations, {r['n_sims']} simulations, "
          f"{r['elapsed_s']:.1f} s): {r['message']}", file=stream)
    print(f"  {'parameter':10s} {'baseline':>11s} {'calibrated':>11s}   bounds", file=stream)
    for k in r["fit"]:
        lo, hi = r["bounds"][k]
        flag = "  (at bound)" if k in r["at_bound"] else ""
        print(f"  {k:10s} {r['initial'][k]:11.5g} {r['calibrated'][k]:11.5g}   {lo:g}..{hi:g}{flag}", file=stream)
    print(f"  cost {r['initial_cost']:.4f} -> {r['final_cost']:.4f}; targets met {r['targets_met']}/{r['targets']}",
          file=stream)
    print(f"  {'residual (error / tolerance)':30s} {'baseline':>9s} {'calibrated':>10s}", file=stream)
    for k in r["final_residuals"]:
        print(f"  {k:30s} {r['initial_residuals'][k]:+9.3f} {r['final_residuals'][k]:+10.3f}", file=stream)


def _fit_list(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--before-base", default="before", help="baseline 'before' set (default: before)")
    p.add_argument("--after-base", default="paper_table1", help="baseline Table 1 set (default: paper_table1)")
    p.add_argument("--fit", type=_fit_list, default=list(DEFAULT_FIT),
                   help=f"comma list of values to fit, of {', '.join(FIT_PARAMETERS)} (default "
                        f"{','.join(DEFAULT_FIT)})")
    p.add_argument("--policy", choices=POLICIES, default="paper_rule_literal",
                   help="policy the paper's numbers are matched with (default: its literal rule)")
    p.add_argument("--duration", type=float, default=10.0, metavar="S")
    p.add_argument("--dt", type=float, default=1e-3, metavar="S")
    p.add_argument("--road-seed", type=int, default=1)
    p.add_argument("--eta-level-weight", type=float, default=0.1,
                   help="least-squares weight of the two absolute eta residuals (default 0.1; see the docstring)")
    p.add_argument("--max-nfev", type=int, default=40, help="least-squares function evaluations (default 40)")
    p.add_argument("--out", default="out/calibrate/calibrated.toml", help="calibrated Table 1 ('after') set")
    p.add_argument("--out-before", help="calibrated 'before' set (default: beside --out, NAME_before.toml)")
    p.add_argument("--json", metavar="OUT", help="write the calibration report as JSON")
    add_executor_arguments(p)


def run(args: argparse.Namespace) -> int:
    if args.max_nfev < 1:
        raise InputError(f"--max-nfev {args.max_nfev}: expected an integer >= 1")
    check_executor_args(args)
    before_base = load_params(args.before_base)
    after_base = load_params(args.after_base)
    t2, bb = table2_road(args.duration, args.dt, args.road_seed), bench_road(args.duration, args.dt)
    out = Path(args.out)
    if out.suffix != ".toml":
        raise InputError(f"--out {out}: expected a .toml path")
    out_before = Path(args.out_before) if args.out_before else out.with_name(f"{out.stem}_before.toml")
    def log(m: str) -> None:
        print(f"[calibrate] {m}", file=sys.stderr, flush=True)

    with executor_from_args(args) as ex:
        cal = Calibration(before_base, after_base, args.fit, ex, args.policy, t2, bb,
                          eta_level_weight=args.eta_level_weight, progress=log)
        log(f"{len(cal.params)} parameters, {ex.describe()}, policy {args.policy}")
        result = run_calibration(cal, args.max_nfev)
        before, after = cal.sets(result.pop("_u"))
    prov = describe(after_base, before_base, result, args.policy, (t2, bb))
    after = dataclasses.replace(after, name=out.stem,
                                description="Table 1 optimum (A, q, ke) with the undocumented values calibrated "
                                            "to Table 2 and the bench test by eha calibrate")
    before = dataclasses.replace(before, name=out_before.stem,
                                 description="Before optimisation: A, q, ke and the undocumented values "
                                             "calibrated to Table 2 and the bench test by eha calibrate")
    write_text_atomic(out, dumps_params(after, prov))
    write_text_atomic(out_before, dumps_params(before, prov))
    result.update({"out": str(out), "out_before": str(out_before), "after_hash": after.hash,
                   "before_hash": before.hash, "policy": args.policy})
    print_result(result)
    print(f"wrote {out} and {out_before}")
    if args.json:
        write_json_atomic(args.json, result)
    return 0
