"""The Table 2 search of tools.paper.table2, end to end: `make table2-search` runs

    python -m tools.table2_search --workers 2 --out tools/data/table2_search.json --plots docs/table2

(one factor at a time from today's reading, then the pairs, then the optimiser for every
figure no reading reaches), writes the committed JSON and one PNG per figure. With
`--plots-only` it redraws the PNGs from an existing file. Never part of `make test`."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from eha_common.fileio import write_json_atomic
from tools.cliargs import add_executor_arguments, check_executor_args, executor_from_args, positive_int
from tools.paper.published import CHANGE_TOLERANCE_PCT, KEYS, PAPER_TABLE2, UNITS
from tools.paper.table2 import (
    CONSISTENT_COST_FACTOR,
    FACTORS,
    SCHEMA,
    SEARCH_FILE,
    VERSION,
    all_four,
    closest_row,
    feasibility,
    load_search,
    mark_consistent,
    movement,
    ofat_readings,
    optimise_figure,
    pair_readings,
    reached_by,
    run_reading_job,
)

TITLES = {"sigma_a": "sigma_a (sprung mass acceleration)", "sigma_fd": "sigma_Fd (tyre dynamic load)",
          "sigma_preg": "sigma_Preg (regenerated power)", "eta": "eta (regeneration efficiency)"}


def log(m: str) -> None:
    print(f"[table2-search] {m}", file=sys.stderr, flush=True)


def run_stage(ex, readings, stage: str, max_nfev: int, *, job=run_reading_job, keys=KEYS,
              log=log) -> list[dict[str, Any]]:
    """Calibrate under every reading, one `job` call per reading on the executor's workers
    (tools.paper.bench_test runs its readings through here too, with its own job and figures)."""
    jobs = [{"reading": _as_dict(r), "max_nfev": max_nfev} for r in readings]
    rows = ex.map_calls(job, jobs, progress=lambda m: log(f"{stage}: {m}"))
    for r in rows:
        r["stage"] = stage
        log(f"  {r['id']:45s} " + " ".join(f"{k} {r['change_pct'][k]:+7.2f}" for k in keys)
            + f"  cost {r['calibration']['cost']:.2f}")
    return rows


def _as_dict(r) -> dict[str, Any]:
    from dataclasses import asdict

    return asdict(r)


def reading_stages(ofat: Sequence, run, movement_of, pairs_of, log=log) -> tuple[list[dict[str, Any]], float,
                                                                                 dict[str, Any], list, float]:
    """The two reading stages of a search (Table 2's and the bench test's): today and one factor
    at a time, then every combination of the other levels of each figure's two most moving
    factors over the consistent readings. `run(readings, stage)` calibrates under readings,
    `movement_of(rows)` and `pairs_of(movement)` are the search's own. Returns the rows (each
    marked consistent or not), today's cost bound, the movement, the pairs and the wall time."""
    t0 = time.perf_counter()
    rows = run(ofat, "ofat")
    for r in rows:
        if r["id"] == "today":
            r["stage"] = "today"
    cost_bound = mark_consistent(rows)
    move = movement_of(rows)
    pairs, pair_rs = pairs_of(move)
    log(f"pairs {pairs}: {len(pair_rs)} readings")
    rows += run(pair_rs, "pair")
    mark_consistent(rows)
    return rows, cost_bound, move, pairs, time.perf_counter() - t0


def search(ex, max_nfev: int, popsize: int, maxiter: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    rows, cost_bound, move, pairs, t_readings = reading_stages(
        ofat_readings(), lambda rs, stage: run_stage(ex, rs, stage, max_nfev), movement, pair_readings)
    optimised: dict[str, Any] = {}
    for k in KEYS:
        if not reached_by(rows, k):
            near = closest_row(rows, k)
            log(f"{k}: no reading within {CHANGE_TOLERANCE_PCT:g} %; optimising under {near['id']}")
            optimised[k] = optimise_figure(ex, near, k, popsize=popsize, maxiter=maxiter, progress=log)
    # and how far today's reading itself gets, with its parameters free in the box, for every
    # figure today's calibration leaves outside the band
    today = next(r for r in rows if r["id"] == "today")
    under_today: dict[str, Any] = {}
    for k in KEYS:
        if not today["within_band"][k]:
            log(f"{k}: outside the band under today's reading; optimising under it")
            under_today[k] = optimise_figure(ex, today, k, popsize=popsize, maxiter=maxiter, progress=log)
    wall = time.perf_counter() - t0
    return {
        "schema": SCHEMA, "version": VERSION,
        "generated_by": "make table2-search (tools/table2_search.py)",
        "design": {
            "factors": {k: list(v) for k, v in FACTORS.items()},
            "stages": ["today and one factor at a time (ofat)",
                       "for each figure its two most moving factors over the consistent readings, every combination "
                       "of their other levels (pair)",
                       "differential evolution over the calibration box for each figure no consistent reading "
                       "reaches, and under today's reading for each figure today's calibration misses"],
            "movement_pct_of_paper_change": move, "pairs": pairs,
            "calibration": {"max_nfev": max_nfev, "as": "eha calibrate (tools/calibrate.py), default fit and weights"},
            "band_pct": CHANGE_TOLERANCE_PCT,
            "consistent": f"calibration cost <= {CONSISTENT_COST_FACTOR:g} x today's ({cost_bound:.3f})",
        },
        "rows": rows,
        "optimised": optimised,
        "optimised_under_today": under_today,
        "feasibility": feasibility(rows, optimised, under_today),
        "all_four_within_band": all_four(rows),
        "n_readings": len(rows),
        "n_simulations": sum(r["calibration"]["n_sims"] + 2 for r in rows)
        + sum(o["convergence"]["n_sims"] for o in (*optimised.values(), *under_today.values())),
        "wall_time_s": {"readings": t_readings, "total": wall},
        "executor": ex.describe(),
    }


def plot(d: dict[str, Any], out: Path) -> list[str]:
    """One PNG per figure: every reading's change beside the paper's and its 30 % band."""
    from tools.outputs.plots import new_figure, save_png

    written = []
    rows = d["rows"]
    for k in KEYS:
        paper = PAPER_TABLE2["change_pct"][k]
        fig, ax = new_figure(width_in=7.5, height_in=max(3.0, 0.16 * len(rows) + 1.2))
        a = ax[0][0]
        ys = list(range(len(rows)))
        vals = [r["change_pct"][k] for r in rows]
        colours = ["tab:gray" if not r["consistent"] else "tab:green" if r["within_band"][k]
                   else ("tab:orange" if r["all_signs"] else "tab:blue") for r in rows]
        a.barh(ys, vals, color=colours, height=0.7)
        band = abs(paper) * CHANGE_TOLERANCE_PCT / 100.0
        a.axvspan(paper - band, paper + band, color="tab:red", alpha=0.12, label=f"paper {paper:+.2f} % +-30 %")
        a.axvline(paper, color="tab:red", lw=1.0)
        a.axvline(0.0, color="black", lw=0.6)
        f = d["feasibility"][k]
        if "best" in f:
            a.axvline(f["best"]["best_change_pct"], color="tab:purple", ls="--", lw=1.0,
                      label=f"optimiser best {f['best']['best_change_pct']:+.2f} %")
        if "under_today" in f:
            a.axvline(f["under_today"]["best_change_pct"], color="tab:brown", ls=":", lw=1.2,
                      label=f"best under today's reading {f['under_today']['best_change_pct']:+.2f} %")
        a.set_yticks(ys)
        a.set_yticklabels([r["id"] for r in rows], fontsize=5.5)
        a.invert_yaxis()
        a.set_xlabel(f"change before -> after, % ({UNITS[k]})")
        a.set_title(f"Table 2 {TITLES[k]}\ngreen: in the band, four signs right; orange: signs right; "
                    f"blue: a sign wrong; grey: not consistent", fontsize=7)
        a.legend(fontsize=6, loc="best")
        written.append(str(save_png(fig, out / f"table2_{k}.png", dpi=80)))
    return written


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.table2_search", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(SEARCH_FILE), help="the JSON of the search (default the committed file)")
    p.add_argument("--plots", metavar="DIR", help="write table2_<figure>.png here")
    p.add_argument("--plots-only", action="store_true", help="only redraw the PNGs from --out")
    p.add_argument("--max-nfev", type=positive_int, default=40, help="calibration evaluations (default 40)")
    p.add_argument("--popsize", type=positive_int, default=6, help="differential evolution popsize (default 6)")
    p.add_argument("--maxiter", type=positive_int, default=25, help="differential evolution generations (default 25)")
    add_executor_arguments(p)
    args = p.parse_args(argv)
    check_executor_args(args)
    out = Path(args.out)
    if not args.plots_only:
        with executor_from_args(args) as ex:
            log(ex.describe())
            d = search(ex, args.max_nfev, args.popsize, args.maxiter)
        write_json_atomic(out, d)
        log(f"{d['n_readings']} readings, {d['n_simulations']} simulations, {d['wall_time_s']['total']:.0f} s; "
            f"wrote {out}")
    d = load_search(out)
    log(f"all four within the band under: {', '.join(d['all_four_within_band']) or 'no reading'}")
    for k, f in d["feasibility"].items():
        log(f"{k}: " + (f"reached by {', '.join(f['reached_by'])}" if "reached_by" in f else
                        f"best {f['best']['best_change_pct']:+.2f} % (paper {f['paper_change_pct']:+.2f} %) "
                        f"under {f['best']['reading']}"))
    if args.plots:
        for path in plot(d, Path(args.plots)):
            log(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
