"""The C build in the loop: a lockstep session with `--firmware c` sends exactly the EHA_CMD
payloads the Python model sends, the fault matrix sees the same ticks, and `eha replay` of a
logged session finds 0 differences through both builds (and finds the difference when the
firmware is not the one that ran)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hil.controller.runner import LockstepRun, run_lockstep
from hil.wire.codec import FrameCodec
from hil.wire.log import read_log
from tools.faults.matrix import MatrixConfig, run_matrix

CODEC = FrameCodec()
CMD_ID = CODEC.spec("EHA_CMD").frame_id


def _cmd_payloads(log):
    return [bytes(f.data) for f in read_log(log) if not f.is_rx and f.arbitration_id == CMD_ID]


@pytest.fixture(scope="module")
def both(tmp_path_factory, c_library):
    d = tmp_path_factory.mktemp("builds")
    out = {}
    for build in ("py", "c"):
        out[build] = run_lockstep(LockstepRun(out_dir=str(d / build), ticks=1500, seed=5, supercap_initial_v=8.95,
                                              firmware=build))
    return out


def test_the_c_build_sends_the_same_commands_as_the_model(both):
    py, c = (_cmd_payloads(both[b].log_path) for b in ("py", "c"))
    assert len(py) == 1500 and py == c
    assert both["c"].record["firmware"]["build"] == "c" and both["py"].record["firmware"]["build"] == "py"
    assert both["c"].record["firmware"]["build_id"] != both["py"].record["firmware"]["build_id"]
    assert both["c"].record["firmware"]["params_hash"] == both["py"].record["firmware"]["params_hash"]


@pytest.mark.parametrize("build", ["py", "c"])
def test_replay_of_a_logged_session_has_no_difference_through_either_build(both, build, tmp_path):
    for ran in ("py", "c"):
        out = tmp_path / f"{ran}.json"
        r = subprocess.run([sys.executable, "-m", "tools.cli", "replay", str(both[ran].log_path), "--firmware", build,
                            "--json", str(out)], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
        res = json.loads(out.read_text())
        assert res["commands"] == 1500 and res["differences"] == 0 and res["mode"] == "lockstep"


def test_replay_names_the_first_difference_when_the_firmware_differs(both):
    r = subprocess.run([sys.executable, "-m", "tools.cli", "replay", str(both["py"].log_path), "--policy", "passive"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "first at tick" in r.stdout and " 0 differences" not in r.stdout


def test_replay_refuses_what_is_not_a_log(tmp_path):
    bad = tmp_path / "x.blf"
    bad.write_bytes(b"LOGG but not really")
    r = subprocess.run([sys.executable, "-m", "tools.cli", "replay", str(bad)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and str(bad) in r.stderr


def test_the_fault_matrix_sees_the_same_ticks_with_the_c_build(tmp_path, c_library):
    only = ["frame_drop", "adc_out_of_range", "supercap_overvoltage"]
    got = {}
    for build in ("py", "c"):
        m = run_matrix(MatrixConfig(logs_dir=tmp_path / build, pre_ticks=150, window_ticks=10, post_ticks=130,
                                    firmware=build), only, progress=lambda msg: None)
        assert m["firmware"]["build"] == build
        got[build] = [(r["fault"], r["detected"], r["firmware_fault_bits"], r["safe_tick"], r["recovery_ticks"])
                      for r in m["faults"]]
    assert got["py"] == got["c"] and all(r[1] for r in got["c"])
