"""The vendored uPlot is the recorded release, byte for byte (hil/live/static/vendor/VENDOR.txt),
and an installed copy of the package carries the page and its scripts."""

from __future__ import annotations

import hashlib
import re
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
VENDOR = ROOT / "hil" / "live" / "static" / "vendor"


def recorded() -> dict[str, str]:
    text = (VENDOR / "VENDOR.txt").read_text(encoding="utf-8")
    return dict(re.findall(r"^\| (uplot/[\w.]+) \| [\w./]+ \| ([0-9a-f]{64}) \|$", text, re.M))


def test_the_vendored_files_are_the_recorded_release():
    files = recorded()
    assert sorted(files) == ["uplot/LICENSE", "uplot/uPlot.iife.min.js", "uplot/uPlot.min.css"]
    for rel, sha in files.items():
        assert hashlib.sha256((VENDOR / rel).read_bytes()).hexdigest() == sha, rel
    assert sorted(p.name for p in (VENDOR / "uplot").iterdir()) == ["LICENSE", "uPlot.iife.min.js", "uPlot.min.css"]
    assert (VENDOR / "uplot" / "uPlot.iife.min.js").read_bytes().startswith(b"/*! https://github.com/leeoniya/uPlot "
                                                                           b"(v1.6.32) */")
    assert "MIT License" in (VENDOR / "uplot" / "LICENSE").read_text()


def test_a_built_wheel_carries_the_page_and_the_vendored_files(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet",
                        "-w", str(tmp_path), str(ROOT)], capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = tmp_path.glob("eha_hil-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    static = ROOT / "hil" / "live" / "static"
    want = {f"hil/live/static/{p.relative_to(static).as_posix()}" for p in static.rglob("*") if p.is_file()}
    assert len(want) == 7 and want <= names, sorted(want - names)
