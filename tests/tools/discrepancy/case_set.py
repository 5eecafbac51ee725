"""The whole discrepancy case set on both generators (bench_files.ALL_CASES), `make
discrepancy-cases`: every file analysed, classified (bench_files.classify) and counted per
generator; the table is printed and written to out/discrepancy-cases.json. Each file's row also
has the gap of the generator's own noiseless force (gap_measurement_floor) and whether a 40 %
shrink is within reach of any model at all (shrink_reachable: that floor <= 0.6 gap_before; null
for a null file). Exit 1 when a file fails. `--scan EFFECT=SIZE,...` instead rebuilds the case of
an effect's smaller size at each size and prints its floor against gap_before (how a smaller
size is checked: the floor at most SCAN_MARGIN of gap_before on both generators). Run from the repository root:
`.venv/bin/python tests/tools/discrepancy/case_set.py`."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import bench_files  # noqa: E402  (the generator lives beside the tests)

from plant_sim.params import load_params  # noqa: E402
from tools.discrepancy import analyse  # noqa: E402
from tools.forcetest.file import read_forcetest  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/discrepancy-cases.json")
    ap.add_argument("--only", nargs="*", default=None, help="case names (default: all)")
    ap.add_argument("--scan", metavar="EFFECT=SIZE,SIZE,...", default=None,
                    help="instead: the effect's smaller-size case at each size, on both generators, with its "
                         "measurement floor against gap_before (how the smaller size is chosen)")
    args = ap.parse_args(argv)
    params = load_params("paper_table1")
    if args.scan:
        return scan(args.scan, params)
    cases = [c for c in bench_files.ALL_CASES if not args.only or c.name in args.only]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases:
            channels, clean = bench_files.simulate_with_truth(case)
            path = bench_files.write_bench_file(case, Path(tmp) / f"{case.name}.csv", channels)
            floor = bench_files.measurement_floor_gap(channels, clean)
            t0 = time.perf_counter()
            report = analyse(read_forcetest(path), params).report
            seconds = time.perf_counter() - t0
            outcome, detail = bench_files.classify(case, report)
            reachable = floor <= 0.6 * report["gap_before"] if case.hidden else None
            if outcome == "fail" and reachable is False:
                detail += f" (out of reach: the measurement chain alone is a gap of {floor:.4f})"
            named = [{"name": e["name"], "alternatives": [a["name"] for a in e["alternatives"]]}
                     for e in report["effects"]]
            rows.append({"case": case.name, "generator": case.generator, "sample_rate_hz": case.sample_rate_hz,
                         "hidden": case.hidden, "named": named, "outcome": outcome, "detail": detail,
                         "gap_before": report["gap_before"], "gap_after": report["gap_after"],
                         "gap_measurement_floor": floor, "shrink_reachable": reachable, "seconds": seconds})
            print(f"{case.name:44s} {case.sample_rate_hz:6.0f} Hz  {outcome:5s} {seconds:5.1f} s  {detail}", flush=True)
    counts = {}
    for gen in sorted({r["generator"] for r in rows}):
        mine = [r for r in rows if r["generator"] == gen]
        counts[gen] = {"files": len(mine), **{k: sum(r["outcome"] == k for r in mine)
                                              for k in ("exact", "group", "null", "fail")},
                       "slowest_s": max(r["seconds"] for r in mine)}
    for gen, c in counts.items():
        print(f"generator {gen}: {c['files']} files, {c['exact']} exact, {c['group']} group-containing, "
              f"{c['null']} null-correct, {c['fail']} failures; slowest {c['slowest_s']:.1f} s")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"counts": counts, "files": rows}, indent=1) + "\n", encoding="utf-8")
    return 1 if any(r["outcome"] == "fail" for r in rows) else 0


#: a smaller size must leave the measurement floor at most this share of gap_before: a 50 % shrink
#: within reach of the true model, 10 points of room over the 40 % rule for the fit's own error
SCAN_MARGIN = 0.5


def scan(spec: str, params) -> int:
    """`--scan EFFECT=SIZE,...`: the case set's slot of EFFECT's smaller size (its sample rate,
    sweep, noise, quantisation and drift) simulated at each size on both generators, with the
    floor, gap_before and their ratio; the smallest size whose ratio is <= SCAN_MARGIN on both
    generators is printed, or that none is."""
    name, _, sizes = spec.partition("=")
    if name not in bench_files.SIZES or not sizes:
        raise SystemExit(f"--scan: expected EFFECT=SIZE,SIZE,... with EFFECT one of {sorted(bench_files.SIZES)}")
    slot = 2 * list(bench_files.SIZES).index(name)
    admitted = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in sorted(float(v) for v in sizes.split(",")):
            ratios = []
            for gen in ("A", "B"):
                case = bench_files._case_for(f"{name}_{size:g}", {name: size}, gen, slot)
                channels, clean = bench_files.simulate_with_truth(case)
                path = bench_files.write_bench_file(case, Path(tmp) / f"{case.name}.csv", channels)
                floor = bench_files.measurement_floor_gap(channels, clean)
                report = analyse(read_forcetest(path), params).report
                ratios.append(floor / report["gap_before"])
                print(f"{gen} {name} {size:g}: {case.sample_rate_hz:.0f} Hz, floor {floor:.4f}, gap_before "
                      f"{report['gap_before']:.4f}, floor / gap_before {ratios[-1]:.3f}, "
                      f"gap_after {report['gap_after']:.4f}", flush=True)
            if max(ratios) <= SCAN_MARGIN:
                admitted.append(size)
    print(f"smallest {name} size with floor <= {SCAN_MARGIN:g} gap_before on both generators: "
          + (f"{min(admitted):g}" if admitted else "none of those scanned"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
