"""`eha faults --json OUT`: the fault-injection matrix over the wire (tools.faults)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from eha_common.fileio import write_json_atomic
from tools.faults import MatrixConfig, run_matrix, table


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
                                                     ""
                                                     ""
                                                     "faults/)")
    parser.add_argument("--pre", type=_count, default=300, help="clean ticks before the fault (multiple of 10)")
    parser.add_argument("--window", type=_count, default=20, help="ticks the fault lasts (multiple of 10)")
    parser.add_argument("--post", type=_count, default=200, help="ticks after the fault (recovery)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--only", action="append", default=None, help="run only this fault (repeatable)")


def run(args: argparse.Namespace) -> int:
    out = Path(args.json)
    logs = Path(args.logs) if args.logs else out.parent / "faults"
    cfg = MatrixConfig(logs_dir=logs, pre_ticks=args.pre, window_ticks=args.window, post_ticks=args.post,
                       seed=args.seed)
    matrix = run_matrix(cfg, args.only, progress=lambda m: print(m, file=sys.stderr, flush=True))
    write_json_atomic(out, matrix)
    print(table(matrix))
    print(f"matrix written to {out}")
    return 0
