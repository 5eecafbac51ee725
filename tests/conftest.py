"""Shared fixtures. Tests drive real things; nothing here mocks a part that runs here."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


# --- snapshots of the command-line contracts ----------------------------------------------
# The JSON files the commands write are contracts that users' scripts rely on: their key sets
# are recorded under tests/snapshots/json/ and any test that reads such a file checks them.
# EHA_UPDATE_SNAPSHOTS=1 rewrites a snapshot (only on purpose: a removed key breaks users).
SNAPSHOTS = REPO / "tests" / "snapshots"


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
        for v in data:
            out |= key_paths(v, f"{prefix}[]")
    return out


def check_snapshot(kind: str, name: str, text: str) -> None:
    import os
    path = SNAPSHOTS / kind / name
    if os.environ.get("EHA_UPDATE_SNAPSHOTS") == "1":
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    assert path.exists(), f"{path}: no snapshot (EHA_UPDATE_SNAPSHOTS=1 records one)"
    assert path.read_text(encoding="utf-8") == text, f"{path}: the contract changed"


@pytest.fixture
def json_keys_snapshot():
    """json_keys_snapshot(name, data): every key path recorded for `name` is still in `data`.
    New keys extend the contract and pass; a removed or renamed one fails, named."""
    import os

    def check(name: str, data) -> None:
        path = SNAPSHOTS / "json" / f"{name}.keys"
        have = key_paths(data)
        if os.environ.get("EHA_UPDATE_SNAPSHOTS") == "1":
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text("\n".join(sorted(have)) + "\n", encoding="utf-8")
        recorded = set(path.read_text(encoding="utf-8").split())
        missing = sorted(recorded - have)
        assert not missing, f"{path}: keys users rely on are gone: {missing}"
    return check
