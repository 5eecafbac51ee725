"""Staleness of a generated constants module, judged on what the firmware stores.

The committed `firmware_py/constants.py` is what is flashed. A fresh `eha gains` on another
machine, or with another numpy/scipy/LAPACK, reproduces the gain table only to about 1e-8
relative: the Riccati and Kalman solutions are iterative floating-point computations. The
firmware keeps every gain as a float32, whose spacing is 2**-23 relative (1.2e-7) at worst,
so such a difference is invisible in flash. A changed parameter, calibration or design, on
the other hand, moves the source hashes and most gains by far more than that.

The rule, per kind of constant:
  * str (the source hashes, the parameter-set name), bool: exact.
  * int: exact, except an integer derived from a float (a code, a count) listed in the
    fresh generation's `preimages`: there a difference of one is accepted only when the
    fresh pre-image float lies within the float tolerance of the rounding boundary that
    separates the two integers.
  * float: |committed - fresh| <= FLOAT32_ULPS ulps of float32 at max(|committed|, |fresh|,
    scale), where `scale` is 0 for a scalar and, for an entry of a tuple, the largest
    magnitude in its block (a per-bin gain block of GT_*, else the whole tuple): an entry that
    is mathematically zero carries rounding noise at the scale of its neighbours, and the
    firmware combines the block's entries in one dot product.
The committed module is read with `ast.literal_eval` (never imported or executed).
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Mapping

from eha_common.errors import InputError
from firmware_py import constants as committed

FLOAT32_ULPS = 2


def ulp32(x: float) -> float:
    """Spacing of float32 numbers at |x| (normal range; the smallest normal's for x = 0)."""
    ax = abs(x)
    if ax < 2.0 ** -126:
        return 2.0 ** -149
    _, e = math.frexp(ax)          # ax = m * 2**e with 0.5 <= m < 1
    return 2.0 ** (e - 24)


def float_tolerance(a: float, b: float, scale: float = 0.0) -> float:
    return FLOAT32_ULPS * ulp32(max(abs(a), abs(b), abs(scale)))


@dataclass(frozen=True)
class Preimage:
    """The float an integer constant was made from, and how: 'round' (to nearest) or 'floor'."""

    value: float
    rounding: str


def read_module_constants(path: str | Path) -> dict[str, Any]:
    """The top-level NAME = literal assignments of a generated module, in file order."""
    p = Path(path)
    tree = ast.parse(p.read_text(encoding="utf-8"), filename=str(p))
    out: dict[str, Any] = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            out[node.targets[0].id] = ast.literal_eval(node.value)
    return out


def _block_size(name: str, n: int, bins: int | None) -> int:
    if bins and name.startswith("GT_") and n % bins == 0 and n > bins:
        return n // bins
    return n


def _near_boundary(pre: Preimage, lo: int) -> bool:
    """Whether the pre-image sits within the float tolerance of the boundary between lo and lo+1."""
    edge = lo + 0.5 if pre.rounding == "round" else lo + 1.0
    return abs(pre.value - edge) <= float_tolerance(pre.value, edge)


def compare_constants(committed: Mapping[str, Any], fresh: Mapping[str, Any],
                      preimages: Mapping[str, Preimage] | None = None) -> list[str]:
    """Every difference that matters, one line each, naming the constant and by how much;
    an empty list when the committed module is current."""
    preimages = preimages or {}
    bins = fresh.get("GT_BINS") if isinstance(fresh.get("GT_BINS"), int) else None
    out: list[str] = []
    for name in sorted(set(committed) - set(fresh)):
        out.append(f"{name}: in the committed module only")
    for name, new in fresh.items():
        if name not in committed:
            out.append(f"{name}: missing from the committed module")
            continue
        old = committed[name]
        if isinstance(new, tuple):
            out.extend(_compare_tuple(name, old, new, bins))
            continue
        line = _compare_scalar(name, old, new, 0.0, preimages.get(name))
        if line is not None:
            out.append(line)
    return out


def _compare_tuple(name: str, old: Any, new: tuple, bins: int | None) -> list[str]:
    if not isinstance(old, tuple) or len(old) != len(new):
        got = f"{len(old)} entries" if isinstance(old, tuple) else type(old).__name__
        return [f"{name}: {got} committed, {len(new)} entries generated"]
    size = _block_size(name, len(new), bins)
    lines: list[str] = []
    moved = 0
    worst: tuple[float, int] = (0.0, -1)
    for i, (o, n) in enumerate(zip(old, new)):
        block = new[(i // size) * size:(i // size + 1) * size]
        scale = max((abs(v) for v in block if isinstance(v, float)), default=0.0)
        line = _compare_scalar(f"{name}[{i}]", o, n, scale, None)
        if line is None:
            continue
        if not (isinstance(n, float) and isinstance(o, (int, float))):
            lines.append(line)
            continue
        moved += 1
        rel = abs(o - n) / max(abs(n), scale, 1e-300)
        if rel > worst[0]:
            worst = (rel, i)
    if moved:
        i = worst[1]
        lines.append(f"{name}: {moved} of {len(new)} entries moved beyond {FLOAT32_ULPS} float32 ulps; the most "
                     f"at [{i}]: committed {old[i]!r}, generated {new[i]!r} ({worst[0]:.3g} relative)")
    return lines


def _compare_scalar(name: str, old: Any, new: Any, scale: float, pre: Preimage | None) -> str | None:
    if isinstance(new, bool) or isinstance(new, str) or isinstance(old, (bool, str)):
        return None if (type(old) is type(new) and old == new) else f"{name}: committed {old!r}, generated {new!r}"
    if isinstance(new, int) and isinstance(old, int):
        if old == new:
            return None
        if pre is not None and abs(old - new) == 1 and _near_boundary(pre, min(old, new)):
            return None
        why = f" (from {pre.value!r}, rounded by {pre.rounding})" if pre is not None else ""
        return f"{name}: committed {old}, generated {new}{why}"
    if isinstance(new, float) and isinstance(old, (int, float)):
        if abs(old - new) <= float_tolerance(old, new, scale):
            return None
        rel = abs(old - new) / max(abs(new), abs(scale), 1e-300)
        return f"{name}: committed {old!r}, generated {new!r} ({rel:.3g} relative)"
    return f"{name}: committed {old!r} ({type(old).__name__}), generated {new!r} ({type(new).__name__})"


def load_constants(path: str | Path):
    """A generated constants module read as data (ast.literal_eval, never executed), for a
    firmware run on other constants than the committed ones. It must define every name the
    committed firmware_py/constants.py defines; the message names the file and what is missing."""
    p = Path(path)
    try:
        values = read_module_constants(p)
    except (OSError, SyntaxError, ValueError) as exc:
        raise InputError(f"{p}: not a generated constants module ({type(exc).__name__}: {exc})") from exc
    expected = [n for n in vars(committed) if n.isupper()]
    missing = [n for n in expected if n not in values]
    if missing:
        raise InputError(f"{p}: missing constant(s) {', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''} "
                         f"(expected the layout of firmware_py/constants.py)")
    return SimpleNamespace(**values)
