"""`eha log2mf4 LOG --out FILE.mf4 [--dbc hil/eha.dbc]`: a BLF/ASC frame log (or an MF4 file,
re-decoded) -> an MF4 measurement file (tools.outputs.mf4): every frame as the ASAM bus-logging group
CAN_DataFrame, and every signal of the DBC's messages as a channel with the DBC's unit, so an
MDF viewer shows physical values.

A BLF/ASC log cut off by a killed session converts up to its last sync and says where it
ended. Exit 0 after writing (the file is read back: every frame must be there); 2 on bad input
(a missing or unreadable log, a bad or truncated MF4, a DBC that does not load)."""

from __future__ import annotations

import argparse

from hil.wire.codec import DBC_PATH
from tools.outputs.mf4 import Mf4FormatError, read_frames, read_mf4, write_mf4


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="BLF or ASC log (python-can), or an MF4 file to decode again")
    parser.add_argument("--out", required=True, metavar="FILE.mf4", help="MF4 file to write")
    parser.add_argument("--dbc", default=str(DBC_PATH), help="DBC that decodes the signals (default: the HIL wire's)")


def run(args: argparse.Namespace) -> int:
    if not args.out.lower().endswith(".mf4"):
        raise Mf4FormatError(f"--out {args.out}: expected a file name ending in .mf4")
    frames, ended = read_frames(args.log)
    counts = write_mf4(args.out, frames, args.dbc)
    back = read_mf4(args.out)
    if len(back) != len(frames):
        raise Mf4FormatError(f"{args.out}: {len(back)} frames read back, {len(frames)} written")
    note = "" if ended == "clean" else f"; the log was {ended}"
    print(f"{args.log}: {counts['frames']} frames -> {args.out}: {counts['decoded']} decoded into "
          f"{counts['signals']} channels of {counts['messages']} messages, {counts['unknown_id']} of ids the DBC "
          f"does not have, {counts['undecodable']} not decodable{note}")
    return 0
