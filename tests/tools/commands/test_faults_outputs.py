"""What `eha faults` leaves for a CI server and a test ticket: the JUnit XML report (parsed
back with the standard library's XML parser against the JUnit structure: testsuites >
testsuite > testcase, failure / skipped) and, beside the matrix JSON, report.html.

One run of two faults over the real wire, on a firmware made deaf to one of them (the
committed constants with the sprung accelerometer's valid band widened to the converter's
whole range, as in test_faults_matrix.py), so the report holds one passing and one failing case."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest
from firmware_variants import deaf_constants
from report_checks import check_self_contained_report

from tools.faults.matrix import TARGET_SAFE_TICKS, passed

ONLY = ["bad_crc", "adc_out_of_range"]


@pytest.fixture(scope="module")
def faults_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults_out")
    module = deaf_constants(tmp)
    out, junit = tmp / "m" / "matrix.json", tmp / "ci" / "faults.xml"
    argv = [sys.executable, "-m", "tools.cli", "faults", "--json", str(out), "--junit", str(junit),
            "--pre", "100", "--window", "10", "--post", "110", "--firmware-constants", str(module)]
    for name in ONLY:
        argv += ["--only", name]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    return r, json.loads(out.read_text()), junit, out.parent


def test_junit_report_has_one_case_per_fault_and_fails_the_undetected_one(faults_run):
    r, matrix, junit, _ = faults_run
    assert r.returncode == 1, r.stdout + r.stderr
    root = ET.parse(junit).getroot()
    assert root.tag == "testsuites"
    suites = root.findall("testsuite")
    assert len(suites) == 1 and suites[0].get("name") == "eha-faults"
    suite = suites[0]
    cases = suite.findall("testcase")
    # the matrix's order, one case per fault run
    assert [c.get("name") for c in cases] == [f["fault"] for f in matrix["faults"]] == ONLY
    rows = {f["fault"]: f for f in matrix["faults"]}
    for c in cases:
        row = rows[c.get("name")]
        assert c.get("classname") == f"eha.faults.{row['side']}"
        assert float(c.get("time")) == pytest.approx(row["wall_s"], abs=1e-3)
        failure = c.findall("failure")
        assert len(failure) == (0 if passed(row) else 1), c.get("name")
    bad = next(c for c in cases if c.get("name") == "adc_out_of_range").find("failure")
    assert bad.get("message") == "fault not detected" and bad.get("type")
    assert not rows["adc_out_of_range"]["detected"] and passed(rows["bad_crc"])
    assert rows["bad_crc"]["ticks_to_safe"] <= TARGET_SAFE_TICKS
    for el in (root, suite):
        assert (el.get("tests"), el.get("failures"), el.get("errors"), el.get("skipped")) == ("2", "1", "0", "0")
    props = {p.get("name"): p.get("value") for p in suite.find("properties")}
    assert props["firmware.build"] == matrix["firmware"]["build"]
    assert props["configuration.target_safe_ticks"] == str(TARGET_SAFE_TICKS)


def test_faults_report_beside_the_matrix_holds_each_faults_ticks(faults_run):
    _, matrix, _, out_dir = faults_run
    text, alts = check_self_contained_report(out_dir / "report.html",
                                             ("identity", "metrics", "matrix", "plots", "faults", "counters"), 1)
    assert any("fault timeline" in a for a in alts)
    matrix_html = text.split('<section id="matrix">')[1].split("</section>")[0]
    for r in matrix["faults"]:
        row = matrix_html.split(f"<td>{r['fault']}</td>")[1].split("</tr>")[0]
        assert f">{r['ticks_to_safe'] if r['ticks_to_safe'] is not None else '-'}</td>" in row, r["fault"]
        assert f">{r['recovery_ticks'] if r['recovery_ticks'] is not None else '-'}</td>" in row, r["fault"]
        assert ("FAIL" in row) == (not passed(r)), r["fault"]
    assert matrix["firmware"]["build_id"] in text.split('<section id="identity">')[1].split("</section>")[0]
