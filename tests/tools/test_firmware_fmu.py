"""The firmware as an FMU (tools.fmi.firmware_fmu, docs/fmi.md): fmpy's validation, a binary
that needs no Python, one doStep per tick and the FMI co-simulation of the firmware FMU with our
plant FMU (tools.fmi.cosim) giving the wire session's commands for the same seed."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tools.fmi.firmware_fmu import INPUTS, OUTPUTS, VARIABLES

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc builds the FMU's binary (.ci/debian/test)")


def _eha(*argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *argv], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("firmware_fmu")


@pytest.fixture(scope="module")
def firmware_fmu(work) -> Path:
    out = work / "eha_firmware.fmu"
    r = _eha("export-fmu", "firmware", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "fmpy validation: no problems" in r.stdout
    return out


def test_the_firmware_fmu_is_valid_fmi_3_with_its_sources_and_a_binary_without_python(firmware_fmu, work):
    from fmpy.model_description import read_model_description
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(firmware_fmu)) == []
    md = read_model_description(str(firmware_fmu))
    assert md.fmiVersion == "3.0" and md.coSimulation.modelIdentifier == "eha_firmware"
    # the model description is the one list, in its order
    assert [(v.name, v.causality, v.type) for v in md.modelVariables] == \
           [(v.name, v.causality, v.type) for v in VARIABLES]
    names = zipfile.ZipFile(firmware_fmu).namelist()
    for f in ("sources/eha_controller.c", "sources/eha_controller.h", "sources/eha_firmware.h",
              "sources/eha_fw_fmu.c", "sources/buildDescription.xml", "binaries/x86_64-linux/eha_firmware.so"):
        assert f in names, f
    # the same firmware sources as the C build's
    repo = Path(__file__).resolve().parents[2] / "firmware_c"
    with zipfile.ZipFile(firmware_fmu) as z:
        assert z.read("sources/eha_controller.c") == (repo / "eha_controller.c").read_bytes()
        z.extract("binaries/x86_64-linux/eha_firmware.so", work / "x")
    elf = subprocess.run(["readelf", "-d", str(work / "x" / "binaries/x86_64-linux/eha_firmware.so")],
                         capture_output=True, text=True, check=True).stdout
    needed = [line.split("[")[1].rstrip("]") for line in elf.splitlines() if "(NEEDED)" in line]
    assert needed and not any("python" in n for n in needed), needed


def test_one_do_step_is_one_tick_of_the_c_build(firmware_fmu):
    from fmpy import extract
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi3 import FMU3Slave
    from fmpy.model_description import read_model_description

    from firmware_c import Controller
    from firmware_py.controller import MODE_BALANCED, MODE_HARVEST
    from firmware_py.hal import HAL_OK, HAL_STALE
    md = read_model_description(str(firmware_fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU3Slave(guid=md.instantiationToken, unzipDirectory=extract(str(firmware_fmu)),
                      modelIdentifier="eha_firmware", instanceName="fw")
    slave.instantiate(logMessage=lambda *a: None)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    ref = Controller(policy=0)
    ints = [v.name for v in OUTPUTS if v.type == "Int32"]
    # a deterministic sweep of the counts around their zero points, the speed at 20 m/s
    for k in range(200):
        counts = [2048 + (37 * k * (i + 1)) % 400 - 200 for i in range(5)]
        counts[3] = 3300
        # the vehicle asks for harvest at tick 100 (a switch and its cross-fade), no news otherwise
        mode = (HAL_OK, MODE_HARVEST) if k == 100 else (HAL_STALE, MODE_BALANCED)
        slave.setInt32([vr[v.name] for v in INPUTS], [HAL_OK, *counts, HAL_OK, 2000, *mode])
        slave.doStep(k * 1e-3, 1e-3)
        fault = ref.step(HAL_OK, counts, HAL_OK, 2000, *mode)
        got = dict(zip(ints, slave.getInt32([vr[n] for n in ints])))
        gates = slave.getBoolean([vr["gate_a"], vr["gate_b"]])
        assert (got["digipot_code"], got["fault"], got["em_state"], got["speed_bin"], got["drive_mode"]) == \
               (ref.digipot_code, fault, ref.em_state, ref.speed_bin, ref.drive_mode), k
        assert (bool(gates[0]), bool(gates[1])) == (bool(ref.gate_a), bool(ref.gate_b))
        assert slave.getFloat64([vr["force_cmd_n"]])[0] == pytest.approx(ref.force_cmd_n, abs=0.0, rel=0.0)
    # a step of another size is refused: one doStep is one control period
    with pytest.raises(FMICallException):
        slave.doStep(0.2, 2e-3)
    slave.terminate()
    slave.freeInstance()


def test_fmi_cosimulation_gives_the_commands_of_the_wire_session_with_the_c_build(firmware_fmu, work):
    plant = work / "eha_plant.fmu"
    assert _eha("export-fmu", "plant", "--out", str(plant)).returncode == 0
    demo = work / "demo"
    r = _eha("demo", "--firmware", "c", "--duration", "1", "--seed", "3", "--seeds", "1", "--modes", "balanced",
             "--out", str(demo))
    assert r.returncode == 0, r.stderr
    out = work / "cosim"
    r = _eha("cosim", "--firmware-fmu", str(firmware_fmu), "--plant-fmu", str(plant), "--out", str(out),
             "--duration", "1", "--seed", "3", "--params", str(demo / "params_bypass.toml"),
             "--supercap-initial-v", "8.9")
    assert r.returncode == 0, r.stderr
    wire = (demo / "controlled" / "plant_truth.csv").read_text().splitlines()
    ours = (out / "plant_truth.csv").read_text().splitlines()
    # the commands the plant applied, step by step (digipot code, gate A, gate B), and with them
    # the whole plant response: the same file
    assert [row.split(",")[1:4] for row in ours] == [row.split(",")[1:4] for row in wire]
    assert len(ours) == 1002 and ours == wire
    codes = {row.split(",")[1] for row in ours[1:]}
    assert len(codes) > 20   # the LQG moves the digipot: the comparison is not of a constant
