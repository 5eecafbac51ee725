"""`eha faults`: all 12 faults over the real wire (spawned plant processes, lockstep), with a
reduced tick count per fault: detection, ticks to the safe state, recovery, no frame lost
from the logs, and the JUnit report a CI server reads (parsed with junitparser)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from firmware_variants import deaf_constants
from junitparser import Failure, JUnitXml

from eha_common.errors import InputError
from firmware_py import constants
from hil.wire.log import read_log
from tools.commands.faults import MatrixConfig, table

EXPECTED = ["frame_drop", "frame_delay", "frame_duplicate", "bad_crc", "stale_alive_counter", "frozen_sensor",
            "adc_out_of_range", "invalid_speed", "supercap_overvoltage", "plant_process_killed",
            "transport_disconnect", "serial_garbage_bytes"]
LINK_GONE = {"plant_process_killed", "transport_disconnect"}


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """The whole matrix as a user runs it: `eha faults --json OUT --junit J.xml`."""
    tmp = tmp_path_factory.mktemp("faults")
    out, junit = tmp / "matrix.json", tmp / "junit" / "faults.xml"
    r = subprocess.run([sys.executable, "-m", "tools.cli", "faults", "--json", str(out), "--junit", str(junit),
                        "--pre", "150", "--window", "10", "--post", "130"], capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(out.read_text()), junit


@pytest.fixture(scope="module")
def matrix(cli_run):
    return cli_run[0]


def test_the_junit_report_has_the_twelve_faults_as_passing_cases(cli_run):
    matrix, junit = cli_run
    suites = list(JUnitXml.fromfile(str(junit)))
    cases = [c for suite in suites for c in suite]
    assert [c.name for c in cases] == EXPECTED == [r["fault"] for r in matrix["faults"]]
    assert sum(s.tests for s in suites) == 12 and sum(s.failures for s in suites) == 0
    assert sum(s.errors for s in suites) == 0 and sum(s.skipped for s in suites) == 0
    assert all(c.is_passed for c in cases) and not any(isinstance(x, Failure) for c in cases for x in c.result)


def test_every_fault_is_detected_and_reaches_the_safe_state(matrix):
    rows = {r["fault"]: r for r in matrix["faults"]}
    assert list(rows) == EXPECTED
    for name, r in rows.items():
        assert r["clean_before_fault"], name  # no fault word before the injection
        assert r["detected"] and r["firmware_fault_bits"], name
        # the slowest rule, the stale one, lets FAULT_STALE_TICKS samples go missing before the fault
        limit = constants.FAULT_STALE_TICKS
        assert r["ticks_to_safe"] is not None and 0 <= r["ticks_to_safe"] <= limit, (name, r["ticks_to_safe"])
    assert rows["frozen_sensor"]["firmware_fault_bits"] == ["adc_stuck"]
    assert rows["adc_out_of_range"]["firmware_fault_bits"] == ["adc_range"]
    assert rows["invalid_speed"]["firmware_fault_bits"] == ["speed_invalid"]
    assert rows["supercap_overvoltage"]["firmware_fault_bits"] == ["overvoltage"]
    assert "session:e2e_crc_errors" in rows["bad_crc"]["detected_by"]
    assert "session:alive_counter_errors" in rows["stale_alive_counter"]["detected_by"]
    assert "session:link_errors" in rows["serial_garbage_bytes"]["detected_by"]
    assert rows["serial_garbage_bytes"]["plant_summary"]["link_errors"] == {} and \
        rows["serial_garbage_bytes"]["session_metrics"]["link_errors"] == {}  # the wrapper's own counters
    assert rows["plant_process_killed"]["plant_exit_code"] == -9
    # every delayed frame missed the tick that waited for it and came later
    delay = rows["frame_delay"]
    assert delay["injector"]["delayed"] >= delay["window_ticks"] and delay["wire_evidence"]["reply_timeouts"] > 0
    assert matrix["configuration"]["delay_s"] > matrix["configuration"]["reply_timeout_s"]
    for name in LINK_GONE:  # the failed sends are fault events of the session record, not exceptions
        assert "session:session_link_events" in rows[name]["detected_by"], name


def test_recovery_after_the_fault_clears(matrix):
    for r in matrix["faults"]:
        if r["fault"] in LINK_GONE:
            assert not r["recovered"], r["fault"]  # the link is gone: a new session is needed
        else:
            assert r["recovered"], r["fault"]
            # the firmware clears a bit after FAULT_RECOVER_TICKS clean ticks (plus the slow
            # supercap/speed frame's 10-tick cycle and the delayed frames still in flight)
            assert constants.FAULT_RECOVER_TICKS - 5 <= r["recovery_ticks"] <= constants.FAULT_RECOVER_TICKS + 25, r


def test_no_frame_is_lost_from_the_logs(matrix):
    for r in matrix["faults"]:
        assert r["frames_lost_from_log"] == 0, r["fault"]
        assert len(read_log(r["log"])) == r["frames_logged"] == r["frames_session"] > 2 * r["injected_at_tick"]
    assert matrix["summary"]["detected"] == 12 and matrix["summary"]["frames_lost_from_log"] == 0
    assert "detected 12/12" in table(matrix)


def test_a_delay_that_would_hide_inside_the_reply_wait_is_refused(tmp_path):
    with pytest.raises(InputError, match="delay_s"):
        MatrixConfig(logs_dir=tmp_path, reply_timeout_s=0.5, delay_s=0.5)


def test_cli_writes_the_matrix_and_refuses_an_unknown_fault(tmp_path, json_keys_snapshot):
    out = tmp_path / "m.json"
    r = subprocess.run([sys.executable, "-m", "tools.cli", "faults", "--json", str(out), "--only", "adc_out_of_range",
                        "--pre", "100", "--window", "10", "--post", "110"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    m = json.loads(out.read_text())
    json_keys_snapshot("faults", m)
    assert m["schema"] == "eha-faults" and [f["fault"] for f in m["faults"]] == ["adc_out_of_range"]
    assert (tmp_path / "faults" / "adc_out_of_range.blf").exists() and "adc_out_of_range" in r.stdout
    bad = subprocess.run([sys.executable, "-m", "tools.cli", "faults", "--json", str(tmp_path / "x.json"), "--only",
                          "meteor"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "meteor" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.json").exists()


def test_a_fault_the_firmware_cannot_see_makes_eha_faults_exit_1(tmp_path):
    """A test-only constants module (the committed one with the sprung accelerometer's valid
    band widened to the whole converter range): the open input reads 4095 counts, inside the
    band, so adc_out_of_range goes undetected and the matrix must fail, naming it."""
    module = deaf_constants(tmp_path)
    out = tmp_path / "m.json"
    r = subprocess.run([sys.executable, "-m", "tools.cli", "faults", "--json", str(out), "--only", "adc_out_of_range",
                        "--pre", "100", "--window", "10", "--post", "110", "--firmware-constants", str(module)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "adc_out_of_range" in r.stderr.splitlines()[-1] and "Traceback" not in r.stderr
    m = json.loads(out.read_text())
    assert m["summary"]["failed"] == ["adc_out_of_range"] and m["summary"]["passed"] == 0
    assert not m["faults"][0]["detected"]
    # the same run on the committed constants passes
    ok = subprocess.run([sys.executable, "-m", "tools.cli", "faults", "--json", str(tmp_path / "ok.json"), "--only",
                         "adc_out_of_range", "--pre", "100", "--window", "10", "--post", "110"],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and json.loads((tmp_path / "ok.json").read_text())["summary"]["failed"] == []


def test_a_constants_file_of_another_layout_is_exit_2(tmp_path):
    bad = tmp_path / "c.py"
    bad.write_text("PARAM_HASH = 'x'\n", encoding="utf-8")
    r = subprocess.run([sys.executable, "-m", "tools.cli", "faults", "--json", str(tmp_path / "m.json"),
                        "--firmware-constants", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and str(bad) in r.stderr and "missing constant" in r.stderr
    assert not (tmp_path / "m.json").exists()
