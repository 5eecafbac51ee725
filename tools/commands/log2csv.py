"""`eha log2csv LOG --out CSV`: a BLF/ASC/MF4 session log of a displacement-controlled force test
(the rig's data acquisition, or the plant's bench-test mode) -> the force-test CSV that
`eha identify` and `eha discrepancy` read (tools/forcetest/file.py).

The log holds CAN frames; one DBC message carries the DAQ sample. Which message and which of
its signals are displacement, force, current and the sample counter is given on the command
line (`--message`, `--displacement`, `--force`, `--current`, `--step`), so a rig with its own
DBC (`--dbc`) converts the same way as the HIL wire (hil/eha.dbc, the default).

Without `--dbc` the defaults are the HIL wire's bench-test DAQ frame (hil.plant.bench_mode
LOG2CSV_DEFAULTS: EHA_DAQ, DaqDisplacement, DaqForce, DaqCurrent, DaqStep x 1 ms), so
`eha log2csv out/bench/frames.blf --out bench.csv` converts a HIL bench log as it is; any of
them can still be given. With `--dbc` the rig's message, displacement and force are needed.

The conversion itself, its checks and its time base are tools.forcetest.fromlog's.
"""

from __future__ import annotations

import argparse

from hil.wire.codec import DBC_PATH
from hil.wire.protocol import LOG2CSV_DEFAULTS
from tools.forcetest.file import write_forcetest
from tools.forcetest.fromlog import LogConversionError, convert


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = LOG2CSV_DEFAULTS
    parser.add_argument("log", help="BLF or ASC log (python-can)")
    parser.add_argument("--out", required=True, metavar="CSV", help="force-test CSV to write")
    parser.add_argument("--dbc", help="DBC with the DAQ message (default: the HIL wire's, with its bench DAQ frame)")
    parser.add_argument("--message", help=f"the DBC message that carries one DAQ sample (default without --dbc: "
                                          f"{d['message']})")
    parser.add_argument("--displacement", metavar="SIGNAL", help=f"its rod displacement signal, m "
                                                                 f"({d['displacement']})")
    parser.add_argument("--force", metavar="SIGNAL", help=f"its load-cell force signal, N ({d['force']})")
    parser.add_argument("--current", metavar="SIGNAL", help=f"its generator current signal, A, if logged "
                                                            f"({d['current']})")
    parser.add_argument("--step", metavar="SIGNAL",
                        help=f"its sample counter (then --sample-period-s is needed) ({d['step']})")
    parser.add_argument("--sample-period-s", type=float,
                        help=f"DAQ sample period for --step, s ({d['sample_period_s']:g})")


def _resolve(args: argparse.Namespace) -> dict:
    """The conversion settings: the flags, filled from the HIL bench DAQ frame without --dbc."""
    roles = ("message", "displacement", "force", "current", "step", "sample_period_s")
    given = {k: getattr(args, k) for k in roles}
    if args.dbc is not None:
        missing = [f"--{k}" for k in ("message", "displacement", "force") if not given[k]]
        if missing:
            raise LogConversionError(f"--dbc {args.dbc}: {', '.join(missing)} needed (the rig DBC's DAQ message "
                                     "and signals; the defaults are only for the HIL wire's EHA_DAQ)")
        return {**given, "dbc_path": args.dbc}
    if given["message"] not in (None, LOG2CSV_DEFAULTS["message"]):
        # another message of the HIL wire: its signals must be named, nothing is guessed
        missing = [f"--{k}" for k in ("displacement", "force") if not given[k]]
        if missing:
            raise LogConversionError(f"--message {given['message']}: {', '.join(missing)} needed")
        return {**given, "dbc_path": DBC_PATH}
    filled = {k: LOG2CSV_DEFAULTS[k] if v is None else v for k, v in given.items()}
    return {**filled, "dbc_path": DBC_PATH}


def run(args: argparse.Namespace) -> int:
    opts = _resolve(args)
    test, stats = convert(args.log, **opts)
    write_forcetest(args.out, test)
    extra = ""
    if "gaps" in stats:
        extra = (f", {int(stats['repeats_dropped'])} repeated frames dropped, {int(stats['gaps'])} gaps "
                 f"({int(stats['samples_missing'])} samples missing)")
    print(f"{args.log}: {int(stats['frames'])} {opts['message']} frames -> {len(test)} samples at "
          f"{test.sample_rate_hz:.6g} Hz{extra}; written {args.out}")
    return 0
