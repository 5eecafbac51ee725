"""asammdf stays out of `import can` in the project's processes, and MF4 still works where it
is used: each case runs in a fresh interpreter, since the point is what an import leaves in
sys.modules."""

from __future__ import annotations

import subprocess
import sys


def _run(code: str) -> str:
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()

def test_the_wire_and_the_cli_import_can_without_asammdf():
    out = _run("import sys, hil.transport.canbus, tools.cli, can; "
               "print('asammdf' in sys.modules, 'pandas' in sys.modules, can.io.mf4.asammdf is None)")
    assert out == "False False True"

def test_a_users_own_import_of_asammdf_is_not_refused():
    assert _run("import hil.wire.codec, can, asammdf; print(asammdf.MDF.__name__)") == "MDF"

def test_mf4_written_after_the_deferral_reads_back_with_python_can(tmp_path):
    out = tmp_path / "f.mf4"
    code = f"""
import can, hil.wire.codec
from tools.outputs.mf4 import mf4_backend
b = mf4_backend()
w = b.MF4Writer({str(out)!r})
for i in range(5):
    w.on_message_received(can.Message(timestamp=100.0 + i * 1e-3, arbitration_id=0x100 + i, data=bytes([i] * 8),
                                      is_extended_id=False))
w.stop()
print([m.arbitration_id for m in b.MF4Reader({str(out)!r})])
"""
    assert _run(code) == str([0x100 + i for i in range(5)])
