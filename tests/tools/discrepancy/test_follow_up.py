"""The follow-up over the wire: a force test from the bench-mode plant process (a 0.5-3 Hz sweep
with a compliant oil column, or with a late force channel) is ambiguous between the two; `eha
discrepancy --follow-up` spawns the plant again with the same rig, runs the designed segment,
appends it and names the hidden one alone. And the same designed segment on a plant started
separately, reached as a rig through python-can (`--interface slcan --channel socket://...`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from hil.controller.bench_session import BenchRun, run_bench
from hil.transport import LOCAL_INTERFACES

# a python-can interface outside the allow-list (one that could send onto the machine's network)
NETWORK_INTERFACE = sorted(set(can.interfaces.VALID_INTERFACES) - LOCAL_INTERFACES)[0]
SWEEP = "0.5:0.03:6,1:0.03:4,2:0.025:3,3:0.02:3"


def rig_params(tmp: Path) -> Path:
    """Table 1 without the rotor inertia: its reflected mass would take up the column's first-order lag."""
    text = (Path(__file__).parents[3] / "plant_sim" / "data" / "paper_table1.toml").read_text()
    assert "rotor_inertia_kg_m2 = 2e-5" in text
    out = tmp / "no_rotor.toml"
    out.write_text(text.replace("rotor_inertia_kg_m2 = 2e-5", "rotor_inertia_kg_m2 = 0.0"))
    return out


@pytest.mark.parametrize("effect, truth", [("oil_compressibility_n_per_m=1.5e5", "oil_compressibility"),
                                           ("sensor_delay_s=0.005", "sensor_delay")])
def test_ambiguous_at_low_frequency_told_apart_over_the_wire(tmp_path, effect, truth):
    params = rig_params(tmp_path)
    first = run_bench(BenchRun(out_dir=str(tmp_path / "test"), segments=SWEEP, effects=(effect,),
                               force_noise_n=2.0, seed=3, params=str(params)))
    out = tmp_path / "disc.json"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "discrepancy", str(first.log_path), "--json", str(out),
                           "--no-png", "--quiet", "--follow-up", "--effect", effect, "--force-noise-n", "2",
                           "--seed", "4", "--plant-params", str(params)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    fu = r["follow_up"]
    before = fu["before"]["effects"]
    # the first pass: one group, the hidden effect and its rival, told apart by nothing
    assert len(before) == 1
    assert {before[0]["name"], *before[0]["alternatives"]} == {"oil_compressibility", "sensor_delay"}
    nx = fu["before"]["next_experiment"]
    assert nx["possible"] and nx["frequency_hz"] > 3.0  # above the sweep: where a lag and a column differ
    assert nx["amplitude_m"] <= nx["limits"]["stroke_m"]
    assert nx["peak_velocity_m_s"] <= nx["limits"]["velocity_m_s"] + 1e-12
    assert nx["predicted_peak_force_n"] <= nx["limits"]["force_n"]
    # the follow-up ran over the wire and decided: the hidden effect alone, no alternative left
    assert fu["ran"] and fu["resolved"] and fu["decided"] == [truth]
    assert fu["samples"] == round(nx["duration_s"] * 1000)
    assert [e["name"] for e in r["effects"]] == [truth]
    assert r["effects"][0]["alternatives"] == []
    assert Path(fu["log"]).exists()
    assert r["gap_after"] <= 0.6 * r["gap_before"]


def test_follow_up_on_a_rig_through_python_can(tmp_path):
    """The rig path: the table (a plant process started on its own, as an operator would set up
    the designed segment) is reached through `can.Bus(interface="slcan", channel="socket://...")`."""
    from hil.controller.spawn import PlantProcess

    params = rig_params(tmp_path)
    effect = "sensor_delay_s=0.005"
    first = run_bench(BenchRun(out_dir=str(tmp_path / "test"), segments=SWEEP, effects=(effect,),
                               force_noise_n=2.0, seed=3, params=str(params)))
    plan = tmp_path / "plan.json"
    cmd = [sys.executable, "-m", "tools.cli", "discrepancy", str(first.log_path), "--no-png", "--quiet"]
    assert subprocess.run([*cmd, "--json", str(plan)], capture_output=True, timeout=300).returncode == 0
    nx = json.loads(plan.read_text())["next_experiment"]
    # the client connects after its first pass over the test (tens of seconds on a loaded
    # machine): the table waits as long as the command may take, not the default 30 s
    rig = PlantProcess(["--mode", "bench", "--transport", "slcan", "--port", "0", "--params", str(params),
                        "--segments", nx["segments_flag"], "--effect", effect, "--force-noise-n", "2", "--seed", "4",
                        "--accept-timeout", "300"])
    try:
        out = tmp_path / "disc.json"
        proc = subprocess.run([*cmd, "--json", str(out), "--follow-up", "--interface", "slcan",
                               "--channel", rig.url, "--seed", "4"], capture_output=True, text=True, timeout=300)
    finally:
        rig.stop(10.0)
    assert proc.returncode == 0, proc.stderr
    fu = json.loads(out.read_text())["follow_up"]
    assert fu["source"].startswith("rig over slcan socket://127.0.0.1:")
    assert fu["resolved"] and fu["decided"] == ["sensor_delay"]
    assert rig.summary is not None and rig.summary["samples"] == fu["samples"]


def test_follow_up_flags_are_checked(tmp_path, bench_file):
    f = bench_file("coulomb_30N")
    base = [sys.executable, "-m", "tools.cli", "discrepancy", str(f), "--json", str(tmp_path / "o.json")]
    for extra, word in ((["--follow-up", "--interface", "slcan"], "--channel"),
                        (["--interface", "slcan", "--channel", "x"], "--follow-up"),
                        (["--follow-up", "--digipot-code", "300"], "--digipot-code"),
                        (["--follow-up", "--interface", NETWORK_INTERFACE, "--channel", "127.0.0.1"], "refused")):
        proc = subprocess.run([*base, *extra], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, (extra, proc.stderr)
        assert word in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o.json").exists()
