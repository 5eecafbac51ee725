"""`eha discrepancy CSV|LOG --json OUT` (also `python -m tools.discrepancy CSV --json OUT`): where
the model and a force test disagree, which effect is missing, and the gap before and after.
The command only: the steps and the JSON layout are tools.discrepancy's.

The input is a force-test CSV (tools/forcetest/file.py) or a BLF/ASC/MF4 bench-mode log, read as
`eha log2csv` reads it with its defaults (the HIL wire's EHA_DAQ) and passed through the same
CSV text, so the result is the one the two steps give.

`--follow-up`: when the result names an ambiguity group, run its next experiment over the
wire, append it to the record and decide. By default on a bench-mode plant process spawned
for it (`python -m hil.plant_server --mode bench --segments <the designed segment>` with
`--effect`, `--plant-params`, `--force-noise-n`, `--seed` passed on: the simulated rig), or,
with `--interface/--channel/--bitrate` as `eha rig` takes them, on a rig whose table runs the
printed segment. The log and session record go to `--follow-up-out` (default
`<OUT stem>.follow_up/`); the JSON is then that of the extended record, with `follow_up`
saying what ran and what the first pass had named.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from eha_common.errors import InputError, TransportError
from eha_common.fileio import write_json_atomic
from plant_sim.params import load_params
from tools.cliargs import check_bitrate, check_interface
from tools.discrepancy.report import png_path_for, report_lines, write_loops_png
from tools.discrepancy.workflow import analyse
from tools.forcetest.file import ForceTest, format_forcetest, parse_forcetest, read_forcetest

LOG_SUFFIXES = (".blf", ".asc", ".mf4")


class DiscrepancyInputError(InputError):
    """A discrepancy input (file or flag) the command cannot use."""


def read_input(path: str | Path) -> ForceTest:
    """A force-test CSV, or a BLF/ASC/MF4 bench-mode log through `eha log2csv`'s conversion and its
    CSV text (the same numbers the two-step route reads)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in LOG_SUFFIXES:
        return read_forcetest(p)
    from hil.wire.codec import DBC_PATH
    from hil.wire.protocol import LOG2CSV_DEFAULTS
    from tools.forcetest.fromlog import convert

    test, _ = convert(p, **LOG2CSV_DEFAULTS, dbc_path=DBC_PATH)
    return parse_forcetest(format_forcetest(test), str(p))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("csv", help="force-test file (tools/forcetest.py format) or a BLF/ASC/MF4 bench-mode log")
    parser.add_argument("--json", metavar="OUT", required=True, help="write the result JSON here "
                        "(the loop plot goes beside it as OUT-stem.loops.png)")
    parser.add_argument("--params", default="paper_table1",
                        help="parameter set for the machine constants (EMF and force per amp, shaft "
                             "ratio) that turn fitted shapes into volts and kg m^2 (default paper_table1)")
    parser.add_argument("--no-png", action="store_true", help="skip the loop plot")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    fu = parser.add_argument_group("follow-up (run the next experiment of an ambiguity group over the wire)")
    fu.add_argument("--follow-up", action="store_true",
                    help="run the designed segment, append it to the record and decide")
    fu.add_argument("--follow-up-out", metavar="DIR", help="log and session record of the follow-up "
                                                           "(default OUT-stem.follow_up/)")
    fu.add_argument("--interface", help="python-can interface of a rig (as eha rig); without it a bench-mode "
                                        "plant process is spawned")
    fu.add_argument("--channel", help="python-can channel of the rig (as eha rig)")
    fu.add_argument("--bitrate", type=int, default=1_000_000, help="CAN bit rate of the rig, bit/s (default 1000000)")
    fu.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE",
                    help="effect of the spawned plant (repeatable, as python -m hil.plant_server --mode bench)")
    fu.add_argument("--plant-params", default="paper_table1", help="parameter set of the spawned plant")
    fu.add_argument("--force-noise-n", type=float, default=0.0, help="load-cell noise of the spawned plant, N RMS")
    fu.add_argument("--seed", type=int, default=1, help="seed sent with the reset (the spawned plant's noise)")
    fu.add_argument("--digipot-code", type=int, default=128, help="digipot code held during the follow-up (0..255)")


def _check_follow_up_flags(args: argparse.Namespace) -> None:
    if (args.interface is None) != (args.channel is None):
        raise DiscrepancyInputError("--interface and --channel: give both (a rig) or neither (a spawned plant)")
    if not args.follow_up and (args.interface or args.effect or args.follow_up_out):
        raise DiscrepancyInputError("--interface/--channel/--effect/--follow-up-out: only with --follow-up")
    if not 0 <= args.digipot_code <= 255:
        raise DiscrepancyInputError(f"--digipot-code {args.digipot_code}: expected 0..255")
    if not (math.isfinite(args.force_noise_n) and args.force_noise_n >= 0):
        raise DiscrepancyInputError(f"--force-noise-n {args.force_noise_n}: expected a number >= 0")
    if args.interface is not None:
        check_interface(args.interface)
        check_bitrate(args.bitrate, DiscrepancyInputError)


def run_follow_up(args: argparse.Namespace, experiment: dict, out_dir: Path) -> tuple[ForceTest, dict]:
    """Run the designed segment over the wire; (the segment as a force test, what ran)."""
    from hil.controller.bench_session import BenchRun, run_bench, run_bench_on
    from hil.transport import TransportConfig

    if args.interface is None:
        run = BenchRun(out_dir=str(out_dir), segments=experiment["segments_flag"], effects=tuple(args.effect),
                       digipot_code=args.digipot_code, params=args.plant_params, seed=args.seed,
                       force_noise_n=args.force_noise_n)
        outcome = run_bench(run)
        source = "spawned bench-mode plant process"
    else:
        cfg = TransportConfig(kind="can", channel=args.channel, interface=args.interface, bitrate=args.bitrate)
        outcome = run_bench_on(cfg, str(out_dir), seed=args.seed, digipot_code=args.digipot_code)
        source = f"rig over {args.interface} {args.channel}"
    test = read_input(outcome.log_path)
    return test, {"source": source, "log": str(outcome.log_path), "record": str(outcome.record_path),
                  "samples": len(test), "segment": experiment["segments_flag"]}


def _named(report: dict) -> list[dict]:
    return [{"name": e["name"], "alternatives": [a["name"] for a in e["alternatives"]]} for e in report["effects"]]


#: the follow-up flags' defaults, for callers that build the namespace of the original flags
FOLLOW_UP_DEFAULTS = {"follow_up": False, "follow_up_out": None, "interface": None, "channel": None,
                      "bitrate": 1_000_000, "effect": [], "plant_params": "paper_table1", "force_noise_n": 0.0,
                      "seed": 1, "digipot_code": 128}


def run(args: argparse.Namespace) -> int:
    for key, value in FOLLOW_UP_DEFAULTS.items():
        if not hasattr(args, key):
            setattr(args, key, value)
    _check_follow_up_flags(args)
    params = load_params(args.params)
    test = read_input(args.csv)
    progress = (lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    res = analyse(test, params, progress)
    out = Path(args.json)
    report = dict(res.report)
    follow_up = None
    if args.follow_up:
        experiment = report.get("next_experiment")
        if not experiment or not experiment.get("possible"):
            follow_up = {"ran": False, "reason": "nothing ambiguous: no experiment to run" if not experiment
                         else experiment["reason"]}
        else:
            fu_dir = Path(args.follow_up_out) if args.follow_up_out else out.with_name(out.stem + ".follow_up")
            progress(f"follow-up: {experiment['group']} at {experiment['frequency_hz']:.3g} Hz, "
                     f"{1e3 * experiment['amplitude_m']:.3g} mm, {experiment['cycles']} cycles")
            try:
                extra, ran = run_follow_up(args, experiment, fu_dir)
            except TransportError as exc:
                print(f"eha discrepancy: follow-up: {exc}", file=sys.stderr)
                return 1
            first = {"effects": _named(report), "gap_before": report["gap_before"], "gap_after": report["gap_after"],
                     "next_experiment": experiment}
            res = analyse([test, extra], params, progress)
            report = dict(res.report)
            group = set(experiment["group"])
            decided = [e["name"] for e in report["effects"] if e["name"] in group]
            still = any(e["name"] in group and e["alternatives"] for e in report["effects"])
            follow_up = {"ran": True, **ran, "before": first, "decided": decided,
                         "resolved": bool(decided) and not still}
    report["follow_up"] = follow_up
    res.report = report
    png = None if args.no_png else png_path_for(out)
    if png is not None:
        write_loops_png(png, res)
    write_json_atomic(out, report)
    for line in report_lines(res, png):
        print(line)
    print(f"  written {out}")
    return 0
