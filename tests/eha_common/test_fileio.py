"""eha_common.fileio over a real process: an output whose write fails half-way (here the file
size limit of the writing process, as a full disk would) leaves the previous file as it was and
no `.part` beside it (docs/architecture.md#output-files)."""

from __future__ import annotations

import errno
import os
import random
import resource
import signal
import subprocess
import sys

import can

from hil.wire.log import read_log, write_frames

LIMIT_BYTES = 64 * 1024


def _frames(n: int, seed: int) -> list[can.Message]:
    rnd = random.Random(seed)   # incompressible payloads: the log is as large as its frames
    return [can.Message(timestamp=1.0 + i * 1e-3, arbitration_id=0x100 + i % 7, is_extended_id=False,
                        data=bytes(rnd.getrandbits(8) for _ in range(8))) for i in range(n)]


def _small_files_only() -> None:
    # in the child before exec: writes past LIMIT_BYTES fail with EFBIG (SIGXFSZ ignored, so the
    # process sees the error instead of being killed by it)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT_BYTES, LIMIT_BYTES))


def test_a_write_that_fails_half_way_keeps_the_previous_file(tmp_path):
    big = write_frames(tmp_path / "big.blf", _frames(20_000, 1))
    assert big.stat().st_size > 4 * LIMIT_BYTES
    target = write_frames(tmp_path / "recovered.blf", _frames(50, 2))    # the previous output
    before = target.read_bytes()
    assert len(before) < LIMIT_BYTES
    r = subprocess.run([sys.executable, "-m", "tools.cli", "log-recover", str(big), "--out", str(target)],
                       capture_output=True, text=True, timeout=120, preexec_fn=_small_files_only)
    assert r.returncode == 1, (r.returncode, r.stdout, r.stderr)
    assert os.strerror(errno.EFBIG) in r.stderr      # "File too large": the write that failed
    assert target.read_bytes() == before and len(read_log(target)) == 50
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.blf", "recovered.blf"]   # no .part left
