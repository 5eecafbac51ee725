"""`eha export --out DIR`: the C header and the golden vectors for the firmware (tools.firmware.export)."""

from __future__ import annotations

import argparse
from pathlib import Path

from eha_common.errors import InputError
from eha_common.fileio import write_text_atomic
from tools.firmware.export import FIRMWARE_C_DIR, HEADER_NAME, SCENARIOS, render_header, render_vectors


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--only", action="append", choices=[s.name for s in SCENARIOS],
                        help="write only this scenario's vectors (repeatable); the header is always written")
    parser.add_argument("--c-dir", default=str(FIRMWARE_C_DIR),
                        help="the C build's copy of the header goes here (default firmware_c/ of this checkout)")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    header = render_header()
    c_dir = Path(args.c_dir)
    if not c_dir.is_dir():
        raise InputError(f"--c-dir {c_dir}: not a directory")
    write_text_atomic(out / HEADER_NAME, header)
    names = set(args.only or [s.name for s in SCENARIOS])
    for sc in SCENARIOS:
        if sc.name in names:
            text = render_vectors(sc)
            write_text_atomic(out / "vectors" / f"{sc.name}.csv", text)
            print(f"wrote {out / 'vectors' / (sc.name + '.csv')}: {text.count(chr(10)) - 8} ticks")
    print(f"wrote {out / HEADER_NAME}")
    c_header = c_dir / HEADER_NAME
    if c_header.is_file() and c_header.read_text(encoding="utf-8") == header:
        print(f"{c_header} is current")
    else:
        write_text_atomic(c_header, header)
        print(f"wrote {c_header}")
    return 0
