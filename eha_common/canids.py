"""CAN identifiers on a command line: `MASTER,SLAVE` pairs such as XCP on CAN's (docs/xcp.md)."""

from __future__ import annotations

from eha_common.errors import InputError


def parse_can_ids(text: str, flag: str) -> tuple[int, int]:
    """MASTER,SLAVE (hex with 0x, or decimal) as two distinct 11-bit identifiers; InputError
    naming `flag` otherwise."""
    parts = [p.strip() for p in text.split(",")]
    try:
        ids = tuple(int(p, 0) for p in parts)
    except ValueError:
        ids = ()
    if len(ids) != 2 or ids[0] == ids[1] or not all(0 <= i <= 0x7FF for i in ids):
        raise InputError(f"{flag} {text!r}: expected MASTER,SLAVE, two distinct 11-bit CAN identifiers "
                         f"(e.g. 0x7F0,0x7F1)")
    return ids  # type: ignore[return-value]
