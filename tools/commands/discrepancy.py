"""`eha discrepancy CSV --json OUT` (also `python -m tools.discrepancy CSV --json OUT`): where
the model and a force test disagree, which effect is missing, and the gap before and after.
The command only: the steps and the JSON layout are tools.discrepancy's."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from eha_common.errors import InputError
from eha_common.fileio import write_json_atomic
from plant_sim.params import load_params
from tools.discrepancy.report import png_path_for, report_lines, write_loops_png
from tools.discrepancy.workflow import analyse
from tools.forcetest import read_forcetest


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("csv", help="force-test file (tools/forcetest.py format)")
    parser.add_argument("--json", metavar="OUT", required=True, help="write the result JSON here "
                        "(the loop plot goes beside it as OUT-stem.loops.png)")
    parser.add_argument("--params", default="paper_table1",
                        help="parameter set for the machine constants (EMF and force per amp, shaft "
                             "ratio) that turn fitted shapes into volts and kg m^2 (default paper_table1)")
    parser.add_argument("--no-png", action="store_true", help="skip the loop plot")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def run(args: argparse.Namespace) -> int:
    params = load_params(args.params)
    test = read_forcetest(args.csv)
    progress = (lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    res = analyse(test, params, progress)
    out = Path(args.json)
    png = None if args.no_png else png_path_for(out)
    if png is not None:
        write_loops_png(png, res)
    write_json_atomic(out, res.report)
    for line in report_lines(res, png):
        print(line)
    print(f"  written {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m tools.discrepancy CSV --json OUT`: the same parser and code as `eha discrepancy`."""
    parser = argparse.ArgumentParser(prog="python -m tools.discrepancy", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except InputError as exc:
        print(f"eha discrepancy: error: {exc}", file=sys.stderr)
        return 2
