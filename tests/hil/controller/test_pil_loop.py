"""The Cortex-M4F image in the loop (`--firmware arm`): the session on the host, the tick on the
emulated MCU over its UART. `eha demo --firmware arm` sends exactly the EHA_CMD payloads of
`--firmware py` for the same seed and records the image's hash; `eha replay --firmware arm`
finds no difference in the model's log; the fault matrix sees the same ticks; a wire-mode campaign
with `firmware = "arm"` builds its parameter set's own image and gives the figures of py."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.wire.codec import FrameCodec
from hil.wire.log import read_log
from tools.faults.matrix import MatrixConfig, run_matrix

REPO = Path(__file__).resolve().parents[3]
CODEC = FrameCodec()
CMD_ID = CODEC.spec("EHA_CMD").frame_id
# the demo's length here: a tick on the emulated MCU costs a few ms of host time, and one second
# of the loop is a thousand EHA_CMD frames to compare, each after the tick that made it
DEMO_S = 1


def _cmd_payloads(log: Path) -> list[bytes]:
    return [bytes(f.data) for f in read_log(log) if not f.is_rx and f.arbitration_id == CMD_ID]


def _eha(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO)


@pytest.fixture(scope="module")
def demos(tmp_path_factory, pil_image):
    d = tmp_path_factory.mktemp("pil_demo")
    out = {}
    for build in ("py", "arm"):
        r = _eha("demo", "--firmware", build, "--duration", str(DEMO_S), "--seeds", "1", "--modes", "balanced",
                 "--out", str(d / build))
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        out[build] = d / build
    return out


def test_the_demo_on_the_emulated_mcu_sends_the_commands_of_the_model(demos, pil_image):
    for run in ("controlled", "passive"):
        py, arm = (_cmd_payloads(demos[b] / run / "frames.blf") for b in ("py", "arm"))
        assert len(py) >= 1000 * DEMO_S and py == arm, run
    rec = json.loads((demos["arm"] / "controlled" / "session.json").read_text())["firmware"]
    sha = hashlib.sha256(pil_image.read_bytes()).hexdigest()
    assert rec["build"] == "arm" and rec["image_sha256"] == sha and rec["build_id"] == sha[:16]
    assert "-M mps2-an386" in rec["qemu"] and "-icount shift=0" in rec["qemu"]
    assert json.loads((demos["py"] / "controlled" / "session.json").read_text())["firmware"]["build"] == "py"


def test_replay_of_the_models_log_through_the_image_finds_no_difference(demos, tmp_path):
    out = tmp_path / "replay.json"
    r = _eha("replay", str(demos["py"] / "passive" / "frames.blf"), "--firmware", "arm", "--json", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(out.read_text())
    assert res["firmware"] == "arm" and res["commands"] >= 1000 * DEMO_S and res["differences"] == 0


def test_the_fault_matrix_sees_the_same_ticks_on_the_emulated_mcu(tmp_path, pil_image):
    only = ["adc_out_of_range"]
    got = {}
    for build in ("py", "arm"):
        m = run_matrix(MatrixConfig(logs_dir=tmp_path / build, pre_ticks=100, window_ticks=10, post_ticks=120,
                                    firmware=build), only, progress=lambda msg: None)
        assert m["firmware"]["build"] == build
        got[build] = [(r["fault"], r["detected"], r["firmware_fault_bits"], r["safe_tick"], r["recovery_ticks"])
                      for r in m["faults"]]
    assert got["py"] == got["arm"] and all(r[1] for r in got["arm"])


CAMPAIGN = """schema = "eha-campaign"
version = 1
name = "pil"
description = "a wire-mode scenario on the emulated MCU beside the model"

[run]
reply_timeout_s = 2.0
timeout_s = 300

[[matrix]]
mode = "wire"
road = "C"
speed_m_s = 20.0
duration_s = 0.3
seed_range = [3, 3]
supercap_initial_v = 8.95
params = "paper_table1"
policy = "lqg"
firmware = ["py", "arm"]
faults = ["none"]
"""


def test_a_wire_campaign_runs_its_parameter_sets_own_image_with_the_models_figures(tmp_path, pil_image):
    spec = tmp_path / "pil.toml"
    spec.write_text(CAMPAIGN, encoding="utf-8")
    out = tmp_path / "out"
    r = _eha("campaign", str(spec), "--out", str(out), "--workers", "1")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    images = list((out / "firmware").glob("designed-paper_table1-*/arm/eha_pil.bin"))
    assert len(images) == 1
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    by = {r["axes"]["firmware"]: r for r in rows}
    assert set(by) == {"py", "arm"}
    assert by["arm"]["metrics"]["sigma_a"] == by["py"]["metrics"]["sigma_a"]
    py, arm = (_cmd_payloads(out / by[b]["logs"] / "frames.blf") for b in ("py", "arm"))
    assert len(py) == 300 and py == arm
