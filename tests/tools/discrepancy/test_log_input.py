"""`eha discrepancy` reads a BLF, ASC or MF4 bench-mode log directly, with exactly the result of
going through `eha log2csv` first; a file that is not MF4 but is named so is exit 2, named."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hil.controller.bench_session import BenchRun, run_bench


def eha(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], capture_output=True, text=True, timeout=240)


@pytest.mark.parametrize("suffix", ["blf", "asc", "mf4"])
def test_log_directly_equals_log2csv_then_csv(tmp_path, suffix):
    outcome = run_bench(BenchRun(out_dir=str(tmp_path / "bench"), segments="1:0.03:4,2:0.025:4,3:0.02:6",
                                 effects=("coulomb_friction_n=60",), force_noise_n=2.0, seed=2,
                                 log_name=f"frames.{'asc' if suffix == 'asc' else 'blf'}"))
    log = outcome.log_path
    if suffix == "mf4":   # the session's crash-safe BLF, written as MF4 as a clean stop does
        assert eha("log2mf4", str(log), "--out", str(tmp_path / "frames.mf4")).returncode == 0
        log = tmp_path / "frames.mf4"
    csv = tmp_path / "bench.csv"
    assert eha("log2csv", str(log), "--out", str(csv)).returncode == 0
    via_csv, direct = tmp_path / "via_csv.json", tmp_path / "direct.json"
    p1 = eha("discrepancy", str(csv), "--json", str(via_csv), "--no-png", "--quiet")
    p2 = eha("discrepancy", str(log), "--json", str(direct), "--no-png", "--quiet")
    assert p1.returncode == 0, p1.stderr
    assert p2.returncode == 0, p2.stderr
    r1, r2 = json.loads(via_csv.read_text()), json.loads(direct.read_text())
    assert r1 == r2
    assert "coulomb_friction" in [e["name"] for e in r2["effects"]]


def test_a_file_named_mf4_that_is_not_mf4_is_exit_2_naming_it(tmp_path):
    f = tmp_path / "test.mf4"
    f.write_bytes(b"MDF     4.10")
    proc = eha("discrepancy", str(f), "--json", str(tmp_path / "o.json"))
    assert proc.returncode == 2
    assert str(f) in proc.stderr and "MF4" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
