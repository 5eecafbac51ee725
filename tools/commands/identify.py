"""`eha identify CSV [--json OUT]`: RLS identification from a force-test file (tools.forcetest.identify)."""

from __future__ import annotations

import argparse
import math

from eha_common.errors import InputError
from eha_common.fileio import write_json_atomic
from tools.forcetest.file import read_forcetest
from tools.forcetest.identify import LABELS, NAMES, UNITS, Identification, identify


def report_lines(ident: Identification, source: str) -> list[str]:
    lines = [f"RLS identification of {source}: {ident.samples} samples from {ident.start_s:g} s, "
             f"forgetting factor {ident.forgetting_factor:.6f}"]
    for name, unit, label in zip(NAMES, UNITS, LABELS):
        e = getattr(ident, name)
        lines.append(f"  {label:<44s} {e.value:12.6g} {unit:<10s} 95% CI [{e.ci95[0]:.6g}, {e.ci95[1]:.6g}]")
    lines.append(f"  residual RMS {ident.rms_residual_n:.3g} N, NRMSE {ident.nrmse:.4f}")
    return lines


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("csv", help="force-test file (see tools/forcetest.py for the format)")
    parser.add_argument("--json", metavar="OUT", help="write the estimates as JSON here")
    parser.add_argument("--start-s", type=float, default=0.0,
                        help="use samples from this time on (the paper: 5 s, to drop the start-up)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--memory-s", type=float, default=5.0,
                       help="forgetting-factor memory in seconds: lambda = 1 - 1/(memory * fs) (default 5)")
    group.add_argument("--forgetting", type=float, help="the forgetting factor lambda itself, 0 < lambda <= 1")


def run(args: argparse.Namespace) -> int:
    if args.memory_s is not None and not (args.memory_s > 0 and math.isfinite(args.memory_s)):
        raise InputError(f"--memory-s {args.memory_s:g}: expected a positive number of seconds")
    test = read_forcetest(args.csv)
    ident = identify(test, start_s=args.start_s, forgetting=args.forgetting, memory_s=args.memory_s)
    for line in report_lines(ident, args.csv):
        print(line)
    if args.json:
        write_json_atomic(args.json, {"source": str(args.csv), **ident.to_dict()})
        print(f"  written {args.json}")
    return 0
