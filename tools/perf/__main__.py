"""`make bench`: run every area's benchmark in one process and write one flat JSON object of
named figures (each a number) to out/bench.json.

Each module in BENCH_MODULES exposes `run(progress) -> dict[str, float]`; ratios are measured
side by side inside one run, never against numbers typed in."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
import time

from eha_common.fileio import write_json_atomic

BENCH_MODULES = [
    "tools.perf.plant",
    "tools.perf.firmware",
    "tools.perf.sessions",
    "tools.perf.optimisers",
    "tools.perf.discrepancy",
    "tools.perf.campaign",
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.perf")
    ap.add_argument("--out", default="out/bench.json")
    ap.add_argument("--only", action="append", metavar="MODULE[:PART,...]",
                    help="run only this module (repeatable); tools.perf.sessions takes parts, the key prefixes of "
                         "its real-time runs: --only tools.perf.sessions:realtime,realtime_live")
    args = ap.parse_args(argv)
    figures: dict[str, float] = {}
    for only in args.only or BENCH_MODULES:
        name, _, part_text = only.partition(":")
        kwargs = {"parts": part_text.split(",")} if part_text else {}
        t0 = time.perf_counter()
        print(f"[bench] {only} ...", file=sys.stderr, flush=True)
        result = importlib.import_module(name).run(lambda msg: print(f"[bench]   {msg}", file=sys.stderr, flush=True),
                                                   **kwargs)
        for key, value in result.items():
            if key in figures:
                raise RuntimeError(f"bench figure {key!r} reported twice")
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise RuntimeError(f"bench figure {key!r} from {name} is not a finite number: {value!r}")
            figures[key] = float(value)
        print(f"[bench] {name} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    write_json_atomic(args.out, figures)
    print(json.dumps(figures, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
