"""`eha faults --json OUT`: the fault-injection matrix over the wire (tools.faults.matrix).

Exit 0 when every fault was detected and the safe state came within the target; 1 when one was
not (the matrix names it); 2 on bad input; 128 + N when signal N stopped the run (the matrix
is written with what ran, and says where it stopped)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from eha_common.errors import InputError
from eha_common.fileio import write_json_atomic, write_text_atomic
from hil.controller.session import add_firmware_argument
from hil.host.stopping import stop_on_signals
from tools.cliargs import add_plant_fmu_arguments, check_plant_fmu_arguments
from tools.faults.matrix import MatrixConfig, junit_xml, run_matrix, table
from tools.faults.report import faults_report
from tools.firmware.constcheck import load_constants
from tools.outputs.mf4 import log_to_mf4


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 10 or v % 10:
        raise argparse.ArgumentTypeError(f"expected a multiple of 10 >= 10, got {v}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", required=True, help="where to write the matrix (JSON)")
    parser.add_argument("--logs", default=None, help="directory of the per-fault BLF logs (default: beside --json, "
                                                     "faults/)")
    parser.add_argument("--pre", type=_count, default=300, help="clean ticks before the fault (multiple of 10)")
    parser.add_argument("--window", type=_count, default=20, help="ticks the fault lasts (multiple of 10)")
    parser.add_argument("--post", type=_count, default=200, help="ticks after the fault (recovery)")
    parser.add_argument("--seed", type=int, default=1)
    add_firmware_argument(parser)
    parser.add_argument("--junit", metavar="FILE", default=None,
                        help="also write the matrix as a JUnit XML report: one test case per fault, failed when the "
                             "fault was not detected or the safe state came later than the target")
    parser.add_argument("--log-format", choices=("blf", "mf4"), default="blf",
                        help="per-fault log format: blf (default) or mf4 (logged as BLF while the case runs, the "
                             "crash-safe log, and written as <fault>.mf4 beside it at a clean stop)")
    parser.add_argument("--only", action="append", default=None, help="run only this fault (repeatable)")
    parser.add_argument("--firmware-constants", metavar="FILE", default=None,
                        help="run the firmware on this generated constants module instead of the committed one "
                             "(the layout of firmware_py/constants.py; read as data, never executed)")
    add_plant_fmu_arguments(parser)


def run(args: argparse.Namespace) -> int:
    out = Path(args.json)
    logs = Path(args.logs) if args.logs else out.parent / "faults"
    extra = {"constants": load_constants(args.firmware_constants)} if args.firmware_constants else {}
    if extra and args.firmware in ("c", "arm"):
        raise InputError(f"--firmware-constants: the {'C build' if args.firmware == 'c' else 'arm image'} has its "
                         f"constants compiled in; use --firmware py")
    check_plant_fmu_arguments(args)
    cfg = MatrixConfig(logs_dir=logs, pre_ticks=args.pre, window_ticks=args.window, post_ticks=args.post,
                       seed=args.seed, firmware=args.firmware, plant_fmu=args.plant_fmu, fmu_map=args.fmu_map,
                       **extra)
    with stop_on_signals() as stop:
        matrix = run_matrix(cfg, args.only, progress=lambda m: print(m, file=sys.stderr, flush=True), stop=stop)
        write_json_atomic(out, matrix)
        if args.junit:
            write_text_atomic(args.junit, junit_xml(matrix, args.only))
        if args.log_format == "mf4":
            for r in matrix["faults"]:
                mf4, counts = log_to_mf4(r["log"])
                print(f"[faults] {r['fault']}: {counts['frames']} frames -> {mf4}", file=sys.stderr, flush=True)
    if stop.requested:
        s = matrix["stop"]
        print(f"eha faults: stopped by {s['reason'].upper()} in {s['at_fault']} at tick {s['at_tick']}; "
              f"matrix of what ran in {out}, logs in {logs}", file=sys.stderr)
        return stop.exit_code()
    html = faults_report(out, matrix)
    print(table(matrix))
    print(f"matrix written to {out}, report {html}" + (f", JUnit report to {args.junit}" if args.junit else ""))
    failed = matrix["summary"]["failed"]
    if failed:
        print(f"eha faults: {len(failed)} fault(s) not detected or not safe within "
              f"{matrix['configuration']['target_safe_ticks']} ticks: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0
