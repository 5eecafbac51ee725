"""Every command's `--help` text is a recorded contract (tests/snapshots/help/): a flag that
disappears or changes its meaning breaks users' scripts. argparse lays help out differently in
other Python minor versions, so the snapshots are per minor version."""

from __future__ import annotations

import contextlib
import importlib
import io
import os
import sys

import pytest
from contract_snapshots import SNAPSHOTS, check_snapshot

from tools.cli import COMMANDS

SNAPSHOTS_DIR = SNAPSHOTS / "help"
UPDATING = os.environ.get("EHA_UPDATE_SNAPSHOTS") == "1"
PY = f"py{sys.version_info.major}.{sys.version_info.minor}"
# (snapshot name, module whose main(argv) is the entry point, argv)
ENTRY_POINTS = [(f"eha-{name}", "tools.cli", [name, "--help"]) for name in COMMANDS] + [
    ("eha", "tools.cli", ["--help"]),
    ("hil.plant_server", "hil.plant_server", ["--help"]),
    ("hil.plant_server-bench", "hil.plant_server", ["--mode", "bench", "--help"]),
    ("hil.busload", "hil.busload", ["--help"]),
    ("hil.throughput", "hil.throughput", ["--help"]),
    ("tools.discrepancy", "tools.discrepancy.__main__", ["--help"]),
]


def help_text(module: str, argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exc:
        importlib.import_module(module).main(argv)
    assert exc.value.code == 0
    return out.getvalue()


@pytest.mark.parametrize("name,module,argv", ENTRY_POINTS, ids=[e[0] for e in ENTRY_POINTS])
def test_help_text_is_the_recorded_contract(name, module, argv, monkeypatch):
    if not (SNAPSHOTS_DIR / PY).is_dir() and not UPDATING:
        pytest.skip(f"help snapshots are recorded for {sorted(p.name for p in SNAPSHOTS_DIR.iterdir())}, not {PY}")
    monkeypatch.setenv("COLUMNS", "200")
    check_snapshot(f"help/{PY}", f"{name}.txt", help_text(module, argv))


