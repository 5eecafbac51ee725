"""Bad input to the tools' commands: exit 2, a one-line message naming the flag or file, and
no output file left behind."""

from __future__ import annotations

import subprocess
import sys

import pytest

CASES = [
    (["optimize", "--pop-size", "2"], "--pop-size"),
    (["optimize", "--workers", "0"], "--workers"),
    (["optimize", "--params", "no_such_set"], "no_such_set"),
    (["sensitivity", "--scheduler", "http://127.0.0.1:8786"], "--scheduler"),
    (["sensitivity", "--span", "1.5"], "--span"),
    (["calibrate", "--fit", "ms,bogus"], "bogus"),
    (["calibrate", "--out", "x.json"], "--out"),
    (["reproduce", "--duration", "-1"], "duration"),
    (["reproduce", "--before", "/nonexistent/b.toml"], "/nonexistent/b.toml"),
]


@pytest.mark.parametrize("argv,needle", CASES)
def test_bad_input_exits_2(tmp_path, argv, needle):
    out = tmp_path / "out.json"
    if argv[0] == "reproduce" or argv[0] in ("optimize", "sensitivity", "calibrate"):
        argv = [*argv, "--json", str(out)]
    proc = subprocess.run([sys.executable, "-m", "tools.cli", *argv], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert not out.exists()
    assert not (tmp_path / "x.json").exists()
