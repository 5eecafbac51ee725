"""`eha a2l --out FILE`: the A2L of the XCP slave (hil.xcp, docs/xcp.md#the-a2l), generated from its
address map: MEASUREMENT for the firmware's signals and the session's link counters,
CHARACTERISTIC for the calibration data (VALUE, VAL_BLK, MAP and CUBOID by speed bin), the
COMPU_METHODs with units, the calibration MEMORY_SEGMENT with its reference and working page,
and the XCP IF_DATA for TCP and CAN.

`--xcp HOST:PORT` is the address a master is told to connect to (default 127.0.0.1:5555; the
slave itself listens where `eha demo --xcp` / `eha rig --xcp` say); `--can-id-master`,
`--can-id-slave`, `--can-bitrate`: the XCP on CAN identifiers and bit rate written (defaults
0x7F0, 0x7F1, 1000000). Prints the file's SHA-256; with every option at its default it is
what the slave answers to GET_ID type 0x80, so a master can check it has the right file.

Exit 0; 2 on a bad option.
"""

from __future__ import annotations

import argparse
import hashlib

from eha_common.errors import InputError
from eha_common.fileio import write_text_atomic
from firmware_py import constants as fw_constants
from hil.xcp.a2l import (
    DEFAULT_CAN_BITRATE,
    DEFAULT_CAN_ID_MASTER,
    DEFAULT_CAN_ID_SLAVE,
    DEFAULT_TCP_HOST,
    DEFAULT_TCP_PORT,
    A2lOptions,
    a2l_sha256,
    a2l_text,
)
from hil.xcp.cli import parse_xcp_address
from hil.xcp.ecu import eha_map, epk_text


class A2lOptionError(InputError):
    pass


def _can_id(text: str) -> int:
    try:
        v = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer (0x7F0 or 2032)") from None
    if not 0 <= v <= 0x7FF:
        raise argparse.ArgumentTypeError(f"{text!r}: a standard (11-bit) CAN identifier is 0..0x7FF")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="the A2L file to write (eha.a2l: GET_ID type 1 names it 'eha')")
    parser.add_argument("--xcp", default=f"{DEFAULT_TCP_HOST}:{DEFAULT_TCP_PORT}", metavar="HOST:PORT",
                        help=f"XCP on TCP address written for the master "
                             f"(default {DEFAULT_TCP_HOST}:{DEFAULT_TCP_PORT})")
    parser.add_argument("--can-id-master", type=_can_id, default=DEFAULT_CAN_ID_MASTER,
                        help=f"XCP on CAN: the master's (command) identifier (default 0x{DEFAULT_CAN_ID_MASTER:X})")
    parser.add_argument("--can-id-slave", type=_can_id, default=DEFAULT_CAN_ID_SLAVE,
                        help=f"XCP on CAN: the slave's (response, DAQ) identifier (default 0x{DEFAULT_CAN_ID_SLAVE:X})")
    parser.add_argument("--can-bitrate", type=int, default=DEFAULT_CAN_BITRATE,
                        help=f"XCP on CAN: the bit rate, bit/s (default {DEFAULT_CAN_BITRATE})")


def run(args: argparse.Namespace) -> int:
    host, port = parse_xcp_address(args.xcp)
    if args.can_id_master == args.can_id_slave:
        raise A2lOptionError(f"--can-id-master and --can-id-slave are both 0x{args.can_id_master:X}: "
                             f"XCP on CAN needs two identifiers")
    if not 10_000 <= args.can_bitrate <= 1_000_000:
        raise A2lOptionError(f"--can-bitrate {args.can_bitrate}: expected 10000..1000000 bit/s (classic CAN)")
    amap, pages = eha_map()
    opt = A2lOptions(tcp_host=host, tcp_port=port, can_id_master=args.can_id_master,
                     can_id_slave=args.can_id_slave, can_bitrate=args.can_bitrate)
    text = a2l_text(amap, pages, opt)
    write_text_atomic(args.out, text)
    digest = hashlib.sha256(text.encode()).hexdigest()
    n_meas = sum(1 for _r, f in amap.fields() if f.kind == "MEASUREMENT")
    n_char = sum(1 for _r, f in amap.fields() if f.kind not in ("MEASUREMENT", "EPK"))
    same = "= GET_ID 0x80 of the slave" if digest == a2l_sha256(amap, pages) else \
        "(other options than the defaults: the slave's GET_ID 0x80 is the default file's)"
    print(f"wrote {args.out}: {n_meas} measurements, {n_char} characteristics, EPK {epk_text(fw_constants)!r}; "
          f"SHA-256 {digest} {same}")
    return 0
