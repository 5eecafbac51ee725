"""The plant process's bench-test mode over the real wire: `python -m hil.plant_server --mode
bench` with one effect switched on, driven by hil.plant.bench_mode.run_bench over the SLCAN socket
transport, logged to a BLF, converted by `eha log2csv` (subprocess, its defaults) and analysed
by `eha discrepancy` (subprocess): the workflow names that effect and its size, and a clean
run names nothing. Plus the EHA_DAQ layout and the bad-flag exits."""

from __future__ import annotations

import json
import subprocess
import sys

import can
import pytest

from hil.controller.bench_session import BenchRun, run_bench
from hil.wire.codec import FrameCodec
from hil.wire.log import read_log
from hil.wire.protocol import DAQ, LOG2CSV_DEFAULTS
from plant_sim.bench import BenchPlant, SineSegment
from plant_sim.params import dumps_params, load_params
from tools.forcetest.file import read_forcetest

#: 5 s at 1 kHz: two groups of segments (the workflow holds each out in turn), peak 0.39 m/s
SEGMENTS = "1.0:0.03:3,2.5:0.025:2"
FRICTION_N = 50.0  # a realistic seal friction (docs/physics.md: tens of N against ~1 kN peaks)
NOISE_N = 2.0  # load-cell noise RMS, about the 0.5 N class of the rig's cell plus DAQ noise
CODE = 128
CODEC = FrameCodec()
#: the paper's parameters with the rotor inertia off, so the only model gap is the one effect
#: switched on (paper_table1's consistent form has J = 2e-5 kg m^2, which the workflow names too)
PARAMS = load_params("paper_table1").with_values(eha={"rotor_inertia_kg_m2": 0.0})


def eha(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def plant(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil.plant_server", *args], capture_output=True, text=True,
                          timeout=60, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def params_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("params") / "no_rotor_inertia.toml"
    p.write_text(dumps_params(PARAMS))
    return str(p)


def _bench_and_analyse(out, params_path, effects):
    outcome = run_bench(BenchRun(out_dir=str(out), segments=SEGMENTS, effects=effects, digipot_code=CODE,
                                 params=params_path, force_noise_n=NOISE_N, seed=3))
    csv = out / "bench.csv"
    conv = eha("log2csv", str(outcome.log_path), "--out", str(csv))
    assert conv.returncode == 0, conv.stderr
    result = out / "discrepancy.json"
    disc = eha("discrepancy", str(csv), "--json", str(result), "--params", params_path, "--no-png", "--quiet")
    assert disc.returncode == 0, disc.stderr
    return outcome, csv, json.loads(result.read_text())


def test_bench_over_the_wire_names_the_plants_friction(tmp_path, params_path):
    outcome, csv, report = _bench_and_analyse(tmp_path, params_path, (f"coulomb_friction_n={FRICTION_N}",))
    rec, summary = outcome.record, outcome.record["plant"]
    # the whole profile, in lockstep, nothing lost or repeated, at the commanded load
    assert summary["reason"] == "stop_frame" and summary["samples"] == summary["profile_samples"] == 5000
    assert summary["e2e_errors"] == 0 and summary["missed_commands"] == 0 and summary["commands_after_end"] == 0
    assert summary["daq_saturated"] == 0 and summary["effects"] == {"coulomb_friction_n": FRICTION_N}
    assert summary["load_resistances_ohm"] == [PARAMS.generator.digipot_resistance_ohm(CODE)]
    m = rec["metrics"]
    assert m["samples"] == 5000 and m["daq_step_errors"] == 0 and m["e2e_errors"] == 0
    assert rec["bus_load_pct"] <= 40.0 and rec["configuration"]["digipot_code"] == CODE
    # the BLF holds both directions: one command per period (+1 ahead of start), one sample each
    frames = read_log(outcome.log_path)
    cmd_id, daq_id = CODEC.spec("EHA_CMD").frame_id, CODEC.spec(DAQ).frame_id
    assert sum(1 for f in frames if f.arbitration_id == cmd_id and not f.is_rx) == 5000
    assert sum(1 for f in frames if f.arbitration_id == daq_id and f.is_rx) == 5000
    assert not any(f.arbitration_id == CODEC.spec("EHA_SENSOR_A").frame_id for f in frames)
    test = read_forcetest(csv)
    assert len(test) == 5000 and test.sample_rate_hz == pytest.approx(1000.0)
    assert max(abs(test.current_a)) > 1.0  # the generator current came over the wire too

    named = {e["name"]: e["parameters"] for e in report["effects"]}
    assert list(named) == ["coulomb_friction"], report["effects"]
    # the noise alone leaves ~0.03 N of standard error on a sign(v) coefficient over 5000
    # samples; measured 49.2 N (-1.5 %: the friction term's smooth sign near v = 0 and the
    # fade-in/out trade with c). 10 % holds that bias with margin and still tells 50 N from the
    # 40 N or 60 N a wrong fit would give
    assert named["coulomb_friction"]["friction_n"] == pytest.approx(FRICTION_N, rel=0.10)
    assert report["gap_after"] <= 0.6 * report["gap_before"], (report["gap_before"], report["gap_after"])


def test_clean_bench_run_names_nothing(tmp_path, params_path):
    outcome, _, report = _bench_and_analyse(tmp_path, params_path, ())
    assert outcome.record["plant"]["effects"] == {} and outcome.record["plant"]["samples"] == 5000
    assert report["effects"] == []


def test_daq_frame_holds_a_30mm_3hz_test_at_its_resolution():
    spec = CODEC.spec(DAQ)
    sig = {s.name: s for s in spec.signals}
    assert spec.cycle_time_ms == 1 and spec.senders == ("PLANT",)
    assert (sig["DaqDisplacement"].scale, sig["DaqForce"].scale, sig["DaqCurrent"].scale) == (1e-5, 0.1, 1e-3)
    # the hardest case: 30 mm at 3 Hz with the most force (digipot code 0) and 60 N friction
    ps = load_params("paper_table1").with_values(effects={"coulomb_friction_n": 60.0})
    run = BenchPlant(ps, (SineSegment(3.0, 0.03, 6),),
                     load_resistance_ohm=ps.generator.digipot_resistance_ohm(0)).run()
    for name, key in (("DaqDisplacement", "displacement_m"), ("DaqForce", "force_N"), ("DaqCurrent", "current_A")):
        peak = max(abs(run[key]))
        assert peak < 0.9 * min(-sig[name].minimum, sig[name].maximum), (name, peak)
    msg = CODEC.encode(DAQ, {"DaqSaturated": 0, "DaqStep": 127, "DaqDisplacement": -4096,
                             "DaqForce": 12345, "DaqCurrent": -11111}, 14, scaling=False)
    back = CODEC.decode(msg)
    assert back.signals["DaqDisplacement"] == pytest.approx(-0.04096)
    assert back.signals["DaqForce"] == pytest.approx(1234.5) and back.signals["DaqCurrent"] == pytest.approx(-11.111)
    assert LOG2CSV_DEFAULTS["message"] == DAQ and {LOG2CSV_DEFAULTS[k] for k in
                                                    ("displacement", "force", "current", "step")} <= set(sig)


def test_load_resistance_setter_is_the_constructor_load():
    seg = (SineSegment(2.0, 0.02, 4),)
    a = BenchPlant(PARAMS, seg, load_resistance_ohm=2.0).run()
    p = BenchPlant(PARAMS, seg)
    p.set_load_resistance(2.0)
    b = p.run()
    assert (a["force_N"] == b["force_N"]).all() and (a["current_A"] == b["current_A"]).all()
    # a lower load means more electrical damping: more force from the switch on
    p = BenchPlant(PARAMS, seg, load_resistance_ohm=50.0)
    first = [p.step().force_n for _ in range(500)]
    p.set_load_resistance(0.1)
    after = [p.step().force_n for _ in range(500)]
    ref = BenchPlant(PARAMS, seg, load_resistance_ohm=50.0).run()["force_N"]
    assert first == list(ref[:500]) and max(abs(x) for x in after) > 1.2 * max(abs(ref[500:1000]))


@pytest.mark.parametrize("flags, named", [
    (["--effect", "bogus_n=1"], "bogus_n"),
    (["--effect", "coulomb_friction_n=-5"], "coulomb_friction_n"),
    (["--effect", "coulomb_friction_n=abc"], "coulomb_friction_n"),
    (["--effect", "coulomb_friction_n"], "coulomb_friction_n"),
    (["--segments", "1.0:0.03:2.5"], "--segments"),
    (["--segments", "1.0:0.2:2"], "amplitude_m"),
    (["--segments", "1.0,0.03"], "--segments"),
    (["--params", "no_such_set"], "no_such_set"),
])
def test_bad_bench_flags_exit_2_naming_them(flags, named):
    r = plant("--mode", "bench", "--transport", "slcan", "--port", "0", "--accept-timeout", "1", *flags)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert named in r.stderr and "PORT" not in r.stdout  # refused before binding
    assert len(r.stderr.strip().splitlines()) == 1


def test_log2csv_with_a_rig_dbc_still_needs_its_names(tmp_path):
    log = tmp_path / "x.blf"
    with can.BLFWriter(str(log)):
        pass
    r = eha("log2csv", str(log), "--out", str(tmp_path / "x.csv"), "--dbc", str(CODEC.dbc_path), timeout=60)
    assert r.returncode == 2 and "--message" in r.stderr and not (tmp_path / "x.csv").exists()


def test_corrupt_command_still_counts_as_the_period(tmp_path, monkeypatch):
    """A command whose CRC-8 fails: the plant steps anyway (lockstep stays in step), counts it
    and holds the last valid load; the session loses no sample."""
    from hil.controller import bench_session
    send = bench_session.BenchSession._send

    def corrupting_send(self, name, values):
        if name == "EHA_CMD" and values["TickIndex"] == 100:
            msg = self.codec.encode(name, values, self.counters.next(name), scaling=False)
            msg.data[0] ^= 0xFF
            self.transport.send(msg)
            self.log.tx(msg)
            return
        send(self, name, values)

    monkeypatch.setattr(bench_session.BenchSession, "_send", corrupting_send)
    outcome = run_bench(BenchRun(out_dir=str(tmp_path), segments="2.0:0.02:1", digipot_code=CODE))
    summary = outcome.record["plant"]
    assert summary["samples"] == outcome.record["metrics"]["samples"] == 1000
    assert summary["e2e_errors"] == 1 and "EHA_CMD" in summary["last_e2e_errors"][0]
    assert summary["load_resistances_ohm"] == [PARAMS.generator.digipot_resistance_ohm(CODE)]
    assert outcome.record["metrics"]["daq_step_errors"] == 0
