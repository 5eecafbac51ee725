"""`eha gains [--check]`: design the gain table and regenerate firmware_py/constants.py, or check
that the committed module is current (tools.firmware.gains, tools.firmware.constcheck)."""

from __future__ import annotations

import argparse
from pathlib import Path

from eha_common.fileio import write_text_atomic
from tools.firmware.gains import CONSTANTS_FILE, generate, stale_constants


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params", default=None,
                        help="parameter set name or TOML path (default: the one named in firmware_py/firmware.toml)")
    parser.add_argument("--calibration", default=None, help="calibration TOML (default "
                                                            "plant_sim/data/calibration.toml)")
    parser.add_argument("--design", default=None, help="firmware design TOML (default firmware_py/firmware.toml)")
    parser.add_argument("--out", default=str(CONSTANTS_FILE), help="generated module path (default "
                                                                   "firmware_py/constants.py)")
    parser.add_argument("--check", action="store_true",
                        help="do not write; exit 1 if the module at --out differs from a fresh generation "
                             "(hashes and integers exactly, floats beyond 2 float32 ulps), naming each constant")


def run(args: argparse.Namespace) -> int:
    fresh = generate(args.params, args.calibration, args.design)
    text, c = fresh.text, fresh.constants
    out = Path(args.out)
    if args.check:
        diffs = stale_constants(out, fresh)
        if diffs:
            print(f"{out}: out of date with its sources (run `eha gains`):")
            for line in diffs:
                print(f"  {line}")
            return 1
        print(f"{out}: up to date (params {c['PARAM_HASH']}, calibration {c['CALIBRATION_HASH']}, "
              f"design {c['DESIGN_HASH']})")
        return 0
    write_text_atomic(out, text)
    print(f"wrote {out}: {c['GT_BINS']} speed bins {c['GT_SPEEDS_M_S'][0]}..{c['GT_SPEEDS_M_S'][-1]} m/s, "
          f"params {c['PARAM_SET_NAME']} {c['PARAM_HASH']}, calibration {c['CALIBRATION_HASH']}, "
          f"max |pole| LQR {c['GT_LQR_POLE_MAX_ABS']:.6f} Kalman {c['GT_KALMAN_POLE_MAX_ABS']:.6f}")
    return 0
