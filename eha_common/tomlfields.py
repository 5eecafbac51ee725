"""The project's small TOML files (parameter sets, calibration, firmware design): one way to
read a file and one reader of typed fields, so every file names what is wrong the same way,
`<file>: [section].key = value: expected ...`.

    data = read_toml(path, CalibrationError, "calibration file")
    v = typed_field(src, "[adc]", table, "bits", int, CalibrationError)
    check_known(src, "[adc]", table, ("bits", "vref_v"), CalibrationError)

Kinds: `str`; `bool` (TOML true/false only); `int` (an integer, or a float with an integral
value); `float` (any finite number, never a bool); `list` (a list of positive numbers,
returned as a tuple of floats). The caller passes its own InputError subclass, so each file
keeps its error type.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, Iterable, Mapping

from eha_common.errors import InputError


def typed_field(src: str, where: str, table: Mapping[str, Any], key: str, kind: type,
                error: type[InputError]) -> Any:
    if key not in table:
        raise error(f"{src}: {where}.{key} is missing")
    v = table[key]
    if kind is bool:
        if not isinstance(v, bool):
            raise error(f"{src}: {where}.{key} = {v!r}: expected true or false")
        return v
    if kind is str:
        if not isinstance(v, str):
            raise error(f"{src}: {where}.{key} = {v!r}: expected a string")
        return v
    if kind is list:
        if not isinstance(v, list) or not all(isinstance(e, (int, float)) and not isinstance(e, bool) and e > 0
                                              for e in v):
            raise error(f"{src}: {where}.{key} = {v!r}: expected a list of positive numbers")
        return tuple(float(e) for e in v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise error(f"{src}: {where}.{key} = {v!r}: expected a number")
    if kind is int:
        if isinstance(v, float) and not v.is_integer():
            raise error(f"{src}: {where}.{key} = {v!r}: expected an integer")
        return int(v)
    if not math.isfinite(v):
        raise error(f"{src}: {where}.{key} = {v!r}: expected a finite number")
    return float(v)


def check_known(src: str, where: str, table: Mapping[str, Any], known: Iterable[str],
                error: type[InputError]) -> None:
    """Refuse keys outside `known`, naming them and what is expected."""
    known = tuple(known)
    extra = sorted(set(table) - set(known))
    if extra:
        raise error(f"{src}: {where} unknown key(s) {', '.join(extra)}; expected: {', '.join(known)}")


def read_toml(path: Path, error: type[InputError], what: str) -> dict[str, Any]:
    """The file's TOML table; `error` naming the file for a missing file ("no such `what`"),
    something that is not UTF-8 text, or invalid TOML."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a directory, expected a {what}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
