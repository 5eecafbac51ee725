"""The C build replays every committed golden vector file with every output identical on
every tick (floats bit for bit), its generated header is current, and its steps carry the
names and the order of firmware_py's."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import b2b_inputs
import pytest

import firmware_c
from firmware_py import controller as py_ctl
from tools.firmware.export import HEADER_NAME, SCENARIOS, read_vectors, render_header

REPO = Path(__file__).resolve().parents[2]
VECTORS = REPO / "tests" / "firmware" / "golden" / "vectors"
C_SOURCE = REPO / "firmware_c" / "eha_controller.c"
STEPS = ("adc_checks", "speed_checks", "mode_checks", "gain_lookup", "kalman_update", "semi_active_law",
         "force_to_code", "energy_manager", "fault_manager")
_f32 = struct.Struct("<f")


def test_every_scenario_has_a_committed_vector_file():
    assert sorted(p.stem for p in VECTORS.glob("*.csv")) == sorted(s.name for s in SCENARIOS)


@pytest.mark.parametrize("name", sorted(s.name for s in SCENARIOS))
def test_golden_vectors_replay_bit_for_bit_through_the_c_build(c_library, name):
    meta, rows = read_vectors(VECTORS / f"{name}.csv")
    ctl = firmware_c.Controller(policy=int(meta["policy"]))
    bad = []
    for row in rows:
        ctl.step(row[1], row[2:7], row[7], row[8], row[9], row[10])
        got = [ctl.digipot_code, int(ctl.gate_a), int(ctl.gate_b), ctl.fault, ctl.em_state, ctl.adc_clipped,
               ctl.drive_mode, ctl.mode_rejects]
        floats = [ctl.force_cmd_n, *ctl.estimate]
        if got != row[11:19] or [_f32.pack(g) for g in floats] != [_f32.pack(w) for w in row[19:]]:
            bad.append((row[0], got, row[11:19], floats, row[19:]))
    b2b_inputs.STATS["vectors_files"] += 1
    b2b_inputs.STATS["vectors_ticks"] += len(rows)
    b2b_inputs.STATS["vectors_mismatched_ticks"] += len(bad)
    assert len(rows) > 0
    assert not bad, f"{name}: {len(bad)} ticks differ, the first: {bad[0]}"


def test_the_c_builds_header_is_what_eha_export_writes():
    assert (REPO / "firmware_c" / HEADER_NAME).read_text(encoding="utf-8") == render_header(), \
        "run `eha export --out <dir>` (it rewrites firmware_c/eha_firmware.h) and commit"


def _c_function_body(name: str) -> str:
    text = C_SOURCE.read_text(encoding="utf-8")
    m = re.search(r"^uint16_t " + name + r"\(.*?^\{(.*?)^\}", text, re.S | re.M)
    assert m, name
    return m.group(1)


def test_each_step_has_a_c_function_and_a_python_method_of_the_same_name():
    text = C_SOURCE.read_text(encoding="utf-8")
    for name in STEPS + ("select_bin", "safe_state"):
        assert re.search(r"^static \w+ " + name + r"\(", text, re.M), f"no C function {name}"
        assert callable(getattr(py_ctl.Controller, name, None)), f"no Python method {name}"


def test_the_c_tick_calls_the_steps_in_the_python_ticks_order():
    import inspect
    py_src = inspect.getsource(py_ctl.Controller._tick)
    c_src = _c_function_body("eha_step")

    def order(src: str, pattern: str) -> list[str]:
        return [m.group(1) for m in re.finditer(pattern, src) if m.group(1) in STEPS]

    py_order = order(py_src, r"self\.(\w+)\(")
    c_order = order(c_src, r"\b(\w+)\(c[,)]")
    assert py_order == c_order == list(STEPS)


def test_library_build_id_names_the_constants_it_was_built_from(c_library):
    from firmware_py import constants as C
    lib = firmware_c.load_library()
    assert lib.build_id == f"{C.PARAM_SET_NAME} {C.PARAM_HASH} {C.CALIBRATION_HASH} {C.DESIGN_HASH}"
    assert len(lib.sha256) == 64 and lib.path == c_library.resolve()


def test_a_missing_library_names_the_make_target(tmp_path):
    with pytest.raises(firmware_c.LibraryMissingError, match="make c-lib"):
        firmware_c.Controller(library=tmp_path / "libeha_fw.so")
    junk = tmp_path / "junk.so"
    junk.write_bytes(b"not a shared object")
    with pytest.raises(firmware_c.LibraryMissingError, match="make c-lib"):
        firmware_c.Controller(library=junk)


def test_policy_is_checked_like_the_python_controller(c_library):
    for bad in (3, -1, 2 ** 40):
        with pytest.raises(ValueError, match="policy"):
            firmware_c.Controller(policy=bad)
        with pytest.raises(ValueError, match="policy"):
            py_ctl.Controller(policy=bad)
