"""`eha identify`: RLS with forgetting on a synthetic force test at the paper's conditions
(1 Hz / 30 mm sine, samples from 5 s, section 3.2) recovers ks = 13 000 N/m and cs = 500 N s/m
within 2 %; bad files exit 2 naming the line or column. Driven through the real CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from tools.commands.identify import identify
from tools.forcetest.file import ForceTest, write_forcetest

KS, CS, C2 = 13000.0, 500.0, 250.0


def paper_test(seed: int = 0, fs: float = 1000.0, noise: float = 5.0) -> ForceTest:
    """Passive-state force test of section 3.2: the table imposes x = 30 mm sin(2 pi t); the
    load cell reads ks x + cs v + C2 v|v| with noise and a 0.5 N step."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 20.0, 1.0 / fs)
    w = 2 * np.pi
    x = 0.030 * np.sin(w * t)
    v = 0.030 * w * np.cos(w * t)
    f = KS * x + CS * v + C2 * v * np.abs(v) + rng.normal(0.0, noise, len(t))
    f = np.round(f / 0.5) * 0.5
    x = np.round((x + rng.normal(0, 2e-6, len(t))) / 1e-6) * 1e-6
    return ForceTest(t, x, f, metadata={"sample_rate_hz": f"{fs:g}"})


def eha(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], capture_output=True, text=True, timeout=120)


def test_recovers_paper_values_through_cli(tmp_path, json_keys_snapshot):
    csv = write_forcetest(tmp_path / "paper.csv", paper_test())
    out = tmp_path / "id.json"
    proc = eha("identify", str(csv), "--start-s", "5", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "ks (spring)" in proc.stdout and "95% CI" in proc.stdout
    res = json.loads(out.read_text())
    json_keys_snapshot("identify", res)
    assert res["ks_n_per_m"]["value"] == pytest.approx(KS, rel=0.02)
    assert res["c_n_s_per_m"]["value"] == pytest.approx(CS, rel=0.02)
    lo, hi = res["ks_n_per_m"]["ci95"]
    assert lo < res["ks_n_per_m"]["value"] < hi and hi - lo < 0.01 * KS
    assert res["samples"] == 15000 and res["start_s"] == 5.0
    # the recursion converged: its last second agrees with the end estimate
    assert res["trajectory"][-1][1] == pytest.approx(res["ks_n_per_m"]["value"], rel=1e-6)


@pytest.mark.parametrize("fs", [500.0, 2000.0])
def test_recovers_at_other_rates_and_ci_covers(fs):
    ident = identify(paper_test(seed=3, fs=fs), start_s=5.0)
    for est, true in ((ident.ks_n_per_m, KS), (ident.c_n_s_per_m, CS)):
        assert est.value == pytest.approx(true, rel=0.02)
        assert est.ci95[0] - 3 * est.std < true < est.ci95[1] + 3 * est.std


def test_forgetting_tracks_a_change():
    # the rig's damping steps from 500 to 800 N s/m at 10 s: a short memory follows it
    base = paper_test(seed=4)
    t, v = base.time_s, 0.03 * 2 * np.pi * np.cos(2 * np.pi * base.time_s)
    f = base.force_n + np.where(t >= 10.0, 300.0 * v, 0.0)
    ft = ForceTest(t, base.displacement_m, f)
    short = identify(ft, start_s=5.0, memory_s=2.0)
    assert short.c_n_s_per_m.value == pytest.approx(800.0, rel=0.03)
    long = identify(ft, start_s=5.0, forgetting=1.0)
    assert 550 < long.c_n_s_per_m.value < 750


def _write(tmp_path, name, lines):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def _rows(n=300):
    return [f"{i * 1e-3:.4f},{0.03 * np.sin(2 * np.pi * i * 1e-3):.6f},{i * 0.5:.3f}" for i in range(n)]


@pytest.mark.parametrize("kind,expect", [
    ("missing", ["missing column", "force_N"]),
    ("nan", ["line 42", "column force_N"]),
    ("time", ["line 102", "column time_s", "does not increase"]),
    ("short", ["20 data rows"]),
    ("text", ["line 12", "column displacement_m", "not a number"]),
])
def test_bad_files_exit_2_naming_the_place(tmp_path, kind, expect):
    header = "time_s,displacement_m,force_N"
    rows = _rows()
    if kind == "missing":
        lines = ["time_s,displacement_m"] + [r.rsplit(",", 1)[0] for r in rows]
    elif kind == "nan":
        rows[40] = rows[40].rsplit(",", 1)[0] + ",NaN"
        lines = [header] + rows
    elif kind == "time":
        rows[100] = "0.0500," + rows[100].split(",", 1)[1]
        lines = [header] + rows
    elif kind == "short":
        lines = [header] + rows[:20]
    else:
        rows[10] = rows[10].split(",")[0] + ",thirty," + rows[10].split(",")[2]
        lines = [header] + rows
    csv = _write(tmp_path, f"{kind}.csv", lines)
    out = tmp_path / "never.json"
    proc = eha("identify", str(csv), "--json", str(out))
    assert proc.returncode == 2
    msg = proc.stderr.strip()
    assert len(msg.splitlines()) == 1 and str(csv) in msg
    for frag in expect:
        assert frag in msg, msg
    assert not out.exists()


def test_bad_flags_exit_2(tmp_path):
    csv = write_forcetest(tmp_path / "p.csv", paper_test())
    assert eha("identify", str(csv), "--start-s", "50").returncode == 2
    assert eha("identify", str(csv), "--forgetting", "1.5").returncode == 2
