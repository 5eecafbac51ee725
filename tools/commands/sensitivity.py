"""`eha sensitivity`: A, q and ke swept over +-20 % (the paper's Figures 6-8; tools.paper.sensitivity)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from eha_common.errors import InputError
from eha_common.fileio import write_json_atomic
from plant_sim.params import load_params
from tools.cliargs import add_executor_arguments, add_simulation_arguments, check_executor_args, executor_from_args
from tools.executor import Evaluation, RoadSpec
from tools.paper.sensitivity import print_report, sweep, write_figures


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", default="calibrated_before",
                   help="the initial set swept around (default calibrated_before, the paper's 'initial values')")
    p.add_argument("--span", type=float, default=0.2, help="relative half-range of each sweep (default 0.2)")
    p.add_argument("--points", type=int, default=9, help="points per sweep, odd so 1.0 is one (default 9)")
    add_simulation_arguments(p)
    p.add_argument("--json", metavar="OUT", help="write the curves and their shape as JSON")
    p.add_argument("--plots", metavar="DIR", help="write one PNG per figure (6, 7, 8) here")
    add_executor_arguments(p)


def run(args: argparse.Namespace) -> int:
    if not 0 < args.span < 1:
        raise InputError(f"--span {args.span}: expected 0 < span < 1")
    if args.points < 3:
        raise InputError(f"--points {args.points}: expected an integer >= 3")
    check_executor_args(args)
    ev = Evaluation(road=RoadSpec(kind="iso8608", duration_s=args.duration, dt_s=args.dt, road_class="C",
                                  speed_m_s=20.0, seed=args.road_seed), policy=args.policy, dt_s=args.dt)
    base = load_params(args.params)
    factors = np.linspace(1.0 - args.span, 1.0 + args.span, args.points)
    def log(m: str) -> None:
        print(f"[sensitivity] {m}", file=sys.stderr, flush=True)

    with executor_from_args(args) as ex:
        r = sweep(ex, base, ev, factors, progress=log)
    if args.plots:
        r["figures"] = write_figures(Path(args.plots), r)
    print_report(r)
    if args.json:
        write_json_atomic(args.json, r)
    return 0
