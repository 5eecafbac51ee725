"""`eha discrepancy CSV --json OUT` and `python -m tools.discrepancy CSV --json OUT` through real
subprocesses: the same JSON, exactly the documented keys, the loop PNG beside it, exit 2 and
no output on a bad file."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

KEYS = {"effects", "gap_before", "gap_after", "nominal", "segments", "candidates", "notes", "next_experiment",
        "follow_up"}


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=240)


@pytest.fixture(scope="module")
def friction_file(bench_file):
    return bench_file("coulomb_80N_1hz_500Hz")


def test_both_entry_points_give_the_same_report(tmp_path, friction_file, json_keys_snapshot):
    out1, out2 = tmp_path / "a" / "eha.json", tmp_path / "b" / "module.json"
    p1 = run("-m", "tools.cli", "discrepancy", str(friction_file), "--json", str(out1))
    p2 = run("-m", "tools.discrepancy", str(friction_file), "--json", str(out2), "--quiet")
    assert p1.returncode == 0, p1.stderr
    assert p2.returncode == 0, p2.stderr
    r1, r2 = json.loads(out1.read_text()), json.loads(out2.read_text())
    json_keys_snapshot("discrepancy", r1)
    assert set(r1) == KEYS
    assert r1 == r2
    assert [e["name"] for e in r1["effects"]] == ["coulomb_friction"]
    assert r1["gap_after"] < 0.6 * r1["gap_before"]
    for e in r1["effects"]:
        assert set(e) == {"name", "parameters", "evidence", "alternatives"}
        assert e["evidence"]["resolvability"]["resolvable"] is True
    png = tmp_path / "a" / "eha.loops.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "b" / "module.loops.png").exists()
    assert str(png) in p1.stdout and "coulomb_friction" in p1.stdout
    assert "  + coulomb_friction" in p1.stderr  # progress of the candidate search


def test_bad_file_exit_2_and_nothing_written(tmp_path, friction_file):
    lines = friction_file.read_text().splitlines()
    bad_line = 40
    cells = lines[bad_line - 1].split(",")
    cells[2] = "inf"
    lines[bad_line - 1] = ",".join(cells)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out.json"
    for args in (("-m", "tools.cli", "discrepancy"), ("-m", "tools.discrepancy")):
        proc = run(*args, str(bad), "--json", str(out))
        assert proc.returncode == 2
        msg = proc.stderr.strip()
        assert len(msg.splitlines()) == 1
        assert str(bad) in msg and f"line {bad_line}" in msg and "column force_N" in msg
    assert not out.exists() and not (tmp_path / "out.loops.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]
    assert run("-m", "tools.cli", "discrepancy", str(bad)).returncode == 2  # --json is required
