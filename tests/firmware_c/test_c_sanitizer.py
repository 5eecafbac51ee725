"""The C tick under -fsanitize=address,undefined (built by make c-lib), in a subprocess: the
golden vectors replay with no difference and no sanitizer report, and random inputs over the
whole C domain (any status, any uint16 count and speed) run with no report."""

from __future__ import annotations

import subprocess
from pathlib import Path

from tools.firmware.export import VECTOR_COLUMNS

REPO = Path(__file__).resolve().parents[2]
VECTORS = sorted((REPO / "tests" / "firmware" / "golden" / "vectors").glob("*.csv"))
ENV = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:exitcode=99",
       "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1:exitcode=98"}


def _run(exe: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=120, env=ENV)


def test_golden_vectors_under_the_sanitizers(asan_replay):
    r = _run(asan_replay, *map(str, VECTORS))
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stderr == ""
    lines = r.stdout.splitlines()
    assert len(lines) == len(VECTORS) == 19
    for line in lines:
        _, ticks, bad = line.rsplit(" ", 2)
        assert int(ticks) > 0 and int(bad) == 0, line


def test_random_inputs_over_the_whole_c_domain_under_the_sanitizers(asan_replay):
    for seed in (1, 2, 3):
        r = _run(asan_replay, "--random", "100000", str(seed))
        assert r.returncode == 0 and r.stderr == "", r.stdout + r.stderr
        assert "fault bits seen 0x00" in r.stdout


def test_the_replay_reports_a_difference(asan_replay, tmp_path):
    """The comparison can fail: one float of one tick changed by one ulp."""
    src = VECTORS[0].read_text(encoding="utf-8").splitlines()
    k = next(i for i, line in enumerate(src) if line.startswith("5,"))
    cells = src[k].split(",")
    import struct
    col = VECTOR_COLUMNS.index("force_cmd_n")
    f = struct.unpack("<f", struct.pack("<f", float(cells[col])))[0]
    bits = struct.unpack("<I", struct.pack("<f", f))[0] + 1
    cells[col] = repr(struct.unpack("<f", struct.pack("<I", bits))[0])
    src[k] = ",".join(cells)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(src) + "\n", encoding="utf-8")
    r = _run(asan_replay, str(bad))
    assert r.returncode == 1 and "first difference at tick 5" in r.stdout and r.stdout.rstrip().endswith(" 1")
