"""Snapshots of the command-line contracts (used by conftest.py and test_cli_contracts.py).

The JSON files the commands write are contracts that users' scripts rely on: their key sets
are recorded under tests/snapshots/json/ and any test that reads such a file checks them.
EHA_UPDATE_SNAPSHOTS=1 rewrites a snapshot (only on purpose: a removed key breaks users).
"""

from __future__ import annotations

import os
from pathlib import Path

SNAPSHOTS = Path(__file__).resolve().parent / "snapshots"


def key_paths(data, prefix: str = "") -> set[str]:
    """Every key path of a JSON value: `a.b` for nested objects, `a[]` for list items (the
    union over the items)."""
    out: set[str] = set()
    if isinstance(data, dict):
        for k, v in data.items():
            p = f"{prefix}.{k}" if prefix else str(k)
            out.add(p)
            out |= key_paths(v, p)
    elif isinstance(data, list):
        if data:
            out.add(f"{prefix}[]")   # a non-empty list: the keys of its items are required
        for v in data:
            out |= key_paths(v, f"{prefix}[]")
    return out


def check_snapshot(kind: str, name: str, text: str) -> None:
    path = SNAPSHOTS / kind / name
    if os.environ.get("EHA_UPDATE_SNAPSHOTS") == "1":
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    assert path.exists(), f"{path}: no snapshot (EHA_UPDATE_SNAPSHOTS=1 records one)"
    assert path.read_text(encoding="utf-8") == text, f"{path}: the contract changed"




def required(recorded: set[str], have: set[str]) -> set[str]:
    """The recorded paths that `have` must hold: the keys of list items only where that list
    is not empty this time (an empty list of fault events has no item keys to check)."""
    out = set()
    for path in recorded:
        lists = [i for i in range(len(path)) if path.startswith("[]", i)]
        if all(path[:i + 2] in have for i in lists):
            out.add(path)
    return out
