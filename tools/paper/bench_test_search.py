"""The bench test search of tools.paper.bench_test, end to end: `make bench-test-search` runs

    python -m tools.paper.bench_test_search --workers 2 --max-nfev 12 --popsize 6 --maxiter 15 \
        --out tools/data/bench_search.json

(one factor at a time from today's reading, then the pairs, then the optimiser for every
figure, and for both at once, that no reading reaches) and writes the committed JSON
(docs/bench-test.md). With `--only IDS` it calibrates just those one-factor readings into a
trial file. Never part of `make test`."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from eha_common.fileio import write_json_atomic
from tools.cliargs import add_executor_arguments, check_executor_args, executor_from_args, positive_int
from tools.executor import Executor
from tools.paper.bench_test import (
    ACCELEROMETER_BANDS,
    BENCH_FACTORS,
    LOWER_MOUNT_MASS_KG,
    RIGID_CONTACT_N_PER_M,
    SCHEMA,
    SEARCH_FILE,
    SETTLE_S,
    VERSION,
    BenchReading,
    both_reached_by,
    closest_row,
    feasibility,
    movement,
    ofat_readings,
    optimise,
    pair_readings,
    reached_by,
    run_reading_job,
)
from tools.paper.published import BENCH_KEYS, CHANGE_TOLERANCE_PCT
from tools.paper.table2 import CONSISTENT_COST_FACTOR
from tools.paper.table2_search import reading_stages
from tools.paper.table2_search import run_stage as table2_run_stage


def log(m: str) -> None:
    print(f"[bench-test-search] {m}", file=sys.stderr, flush=True)


def run_stage(ex: Executor, readings: Sequence[BenchReading], stage: str, max_nfev: int) -> list[dict[str, Any]]:
    return table2_run_stage(ex, readings, stage, max_nfev, job=run_reading_job, keys=BENCH_KEYS, log=log)


def search(ex: Executor, max_nfev: int, popsize: int, maxiter: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    rows, cost_bound, move, pairs, t_readings = reading_stages(
        ofat_readings(), lambda rs, stage: run_stage(ex, rs, stage, max_nfev), movement, pair_readings, log=log)
    optimised: dict[str, Any] = {}
    for k in (*BENCH_KEYS, "both"):
        if not (both_reached_by(rows) if k == "both" else reached_by(rows, k)):
            near = closest_row(rows, k)
            log(f"{k}: no reading within {CHANGE_TOLERANCE_PCT:g} %; optimising under {near['id']}")
            optimised[k] = optimise(ex, near, k, popsize=popsize, maxiter=maxiter, progress=log)
    today = rows[0]
    under_today: dict[str, Any] = {}
    for k in BENCH_KEYS:
        if not today["within_band"][k] and not (k in optimised and optimised[k]["reading"] == "today"):
            log(f"{k}: outside the band under today's reading; optimising under it")
            under_today[k] = optimise(ex, today, k, popsize=popsize, maxiter=maxiter, progress=log)
    wall = time.perf_counter() - t0
    every = (*optimised.values(), *under_today.values())
    return {
        "schema": SCHEMA, "version": VERSION,
        "generated_by": "make bench-test-search (tools/paper/bench_test_search.py)",
        "design": {
            "factors": {k: list(v) for k, v in BENCH_FACTORS.items()},
            "stages": ["today and one factor at a time (ofat)",
                       "for each bench figure its two most moving factors over the consistent readings, every "
                       "combination of their other levels (pair)",
                       "differential evolution over the calibration box for each figure (and for both at once) no "
                       "consistent reading reaches, and under today's reading for each figure today's calibration "
                       "misses"],
            "movement_pct_of_paper_change": move, "pairs": pairs,
            "calibration": {"max_nfev": max_nfev, "as": "eha calibrate (tools/calibrate.py), default fit and "
                                                        "weights, the bench residuals on the reading's rig, Table 2 "
                                                        "under today's reading"},
            "band_pct": CHANGE_TOLERANCE_PCT,
            "consistent": f"calibration cost <= {CONSISTENT_COST_FACTOR:g} x today's ({cost_bound:.3f})",
            "rig": {"rigid_contact_n_per_m": RIGID_CONTACT_N_PER_M, "lower_mount_mass_kg": LOWER_MOUNT_MASS_KG,
                    "settle_s": SETTLE_S, "accelerometer_bands_hz": ACCELEROMETER_BANDS},
        },
        "rows": rows,
        "optimised": optimised,
        "optimised_under_today": under_today,
        "feasibility": feasibility(rows, optimised, under_today),
        "n_readings": len(rows),
        "n_simulations": sum(r["calibration"]["n_sims"] + 4 for r in rows)
        + sum(o["convergence"]["n_sims"] for o in every),
        "wall_time_s": {"readings": t_readings, "total": wall},
        "executor": ex.describe(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.paper.bench_test_search",
                                description="the search over the bench test's readings (docs/bench-test.md)")
    p.add_argument("--out", default=str(SEARCH_FILE), help="the JSON of the search (default the committed file)")
    p.add_argument("--max-nfev", type=positive_int, default=15, help="calibration evaluations (default 15)")
    p.add_argument("--popsize", type=positive_int, default=6, help="differential evolution popsize (default 6)")
    p.add_argument("--maxiter", type=positive_int, default=20, help="differential evolution generations (default 20)")
    p.add_argument("--only", metavar="IDS", help="only these readings (comma list of ids; a trial run, no pairs "
                                                 "and no optimiser)")
    add_executor_arguments(p)
    args = p.parse_args(argv)
    check_executor_args(args)
    out = Path(args.out)
    with executor_from_args(args) as ex:
        log(ex.describe())
        if args.only:
            want = args.only.split(",")
            rows = run_stage(ex, [r for r in ofat_readings() if r.ident() in want], "trial", args.max_nfev)
            write_json_atomic(out, {"schema": "eha-bench-trial", "rows": rows})
            return 0
        d = search(ex, args.max_nfev, args.popsize, args.maxiter)
    write_json_atomic(out, d)
    log(f"{d['n_readings']} readings, {d['n_simulations']} simulations, {d['wall_time_s']['total']:.0f} s; "
        f"wrote {out}")
    for k, f in d["feasibility"].items():
        log(f"{k}: " + (f"reached by {', '.join(f['reached_by'])}" if "reached_by" in f else
                        f"best {f['best']['best_change_pct']} (distance {f['best']['best_distance_pct']:.1f} %) "
                        f"under {f['best']['reading']}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
