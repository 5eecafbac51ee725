"""`eha log-recover LOG --out FILE`: a complete, valid log from a frame log that a killed
session left behind (hil.wire.log: frame logs grow in place and are durable up to their last
sync). Every frame up to the cut is kept; the command says how many and where the log ended."""

from __future__ import annotations

import argparse
from pathlib import Path

from eha_common.errors import InputError
from hil.wire.log import recover_frames, write_frames


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="the BLF or ASC log to recover")
    parser.add_argument("--out", required=True, help="the recovered log (.blf or .asc; may differ from LOG's)")


def run(args: argparse.Namespace) -> int:
    src, out = Path(args.log), Path(args.out)
    if src.resolve() == out.resolve():
        raise InputError(f"--out {out}: is LOG itself; write the recovered log to another file")
    frames, ended = recover_frames(src)
    write_frames(out, frames)
    print(f"recovered {len(frames)} frames from {src} ({ended}) into {out}")
    return 0
