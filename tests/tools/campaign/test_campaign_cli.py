"""`eha campaign` as a user runs it: real subprocesses, real plant processes over 127.0.0.1, real
files. campaigns/ci.toml passes every invariant; a campaign killed by SIGKILL mid-way and run
again ends with the table of an uninterrupted run; SIGTERM or SIGHUP stops it with 128 + N and
what finished kept; a firmware built on a test-only constants module (dead time of one tick) fails
`dead_time` and exits 1."""

from __future__ import annotations

import csv
import json
import os
import select
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from c_build import have_gcc

from tools.campaign.invariants import NAMES
from tools.campaign.results import TIMING_COLUMNS

REPO = Path(__file__).resolve().parents[3]
CI = REPO / "campaigns" / "ci.toml"
CI_SCENARIOS = 30
RUN_TIMEOUT_S = 240


def _argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "tools.cli", "campaign", *args]


def _table(out: Path) -> list[dict]:
    with (out / "results.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def _lines_until(proc: subprocess.Popen, predicate, timeout_s: float) -> list[str]:
    """stdout lines of `proc` until one satisfies `predicate` (bounded by `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    fd = proc.stdout.fileno()
    buf, lines = b"", []
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            break
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        buf += chunk
        while b"\n" in buf:
            raw, buf = buf.split(b"\n", 1)
            lines.append(raw.decode())
            if predicate(lines[-1]):
                return lines
    raise AssertionError(f"no such line within {timeout_s} s; got {lines[-5:]}")


def _stopped_after(argv: list[str], first: str, sig: int, timeout_s: float) -> tuple[int, str]:
    """Run `argv`, send `sig` to it (its pid) once a stdout line starts with `first`; its exit
    code and stderr."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    try:
        _lines_until(proc, lambda line: line.startswith(first), timeout_s)
        os.kill(proc.pid, sig)
        code = proc.wait(60)
        return code, proc.stderr.read().decode()
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()


@pytest.fixture(scope="module")
def ci_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign") / "ci"
    t0 = time.perf_counter()
    r = subprocess.run(_argv(str(CI), "--out", str(out)), capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
                       cwd=REPO)
    return r, out, time.perf_counter() - t0


def test_ci_campaign_holds_every_invariant(ci_run, json_keys_snapshot):
    r, out, wall = ci_run
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert r.stdout.splitlines()[0].startswith(f"campaign ci: {CI_SCENARIOS} scenarios")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ran"] == summary["passed"] == CI_SCENARIOS and summary["failed"] == []
    for name in NAMES:
        assert summary["invariants"][name]["fail"] == 0, name
    # both modes, both builds, faults that were actually injected, detected and recovered from
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == CI_SCENARIOS and len({r["id"] for r in rows}) == CI_SCENARIOS
    assert {(r["axes"]["mode"], r["axes"]["firmware"]) for r in rows} == {
        ("inprocess", "py"), ("inprocess", "c"), ("wire", "py"), ("wire", "c")}
    faulted = [r for r in rows if r["axes"]["fault"] != "none"]
    assert faulted and all(r["invariants"]["fault_detected"]["verdict"] == "pass" for r in faulted)
    assert all(r["invariants"]["recovery"]["verdict"] == "pass" for r in faulted)
    wire = [r for r in rows if r["axes"]["mode"] == "wire"]
    assert all(r["metrics"]["frames_lost"] == 0 and (out / r["logs"] / "frames.blf").is_file() for r in wire)
    # supercap_max over the wire holds the bank's own voltage, the truth CSV's supercap_bank_v
    for r in wire:
        with (out / r["logs"] / "plant_truth.csv").open(newline="") as fh:
            truth = list(csv.DictReader(fh))
        bank = max(float(t["supercap_bank_v"]) for t in truth)
        assert r["invariants"]["supercap_max"]["value"] == r["metrics"]["supercap_bank_v_max"] == bank
        assert r["metrics"]["supercap_v_max"] == max(float(t["supercap_voltage_v"]) for t in truth)
    # the energy manager switched (the dead-time check saw a switch) in every scenario
    assert all(r["invariants"]["dead_time"]["verdict"] == "pass" and r["metrics"]["min_dead_gap_ticks"] >= 2
               for r in rows)
    # each parameter set's own table: the designed module and its C library in the output dir
    assert list((out / "firmware").glob("designed-paper_table1-*/constants.py"))
    assert list((out / "firmware").glob("designed-paper_table1-*/c/libeha_fw.so"))
    # the same scenario in both builds gives the same figures (the C build follows the model)
    by = {(r["axes"]["mode"], r["axes"]["road"], r["axes"]["speed_m_s"], r["axes"]["fault"], r["axes"]["firmware"]):
          r["metrics"] for r in rows}
    for (mode, road, speed, fault, fw), m in by.items():
        if fw == "py":
            assert by[(mode, road, speed, fault, "c")]["sigma_a"] == m["sigma_a"]
    # the key sets users' scripts read: a result row (a faulted wire one has them all), the summary
    json_keys_snapshot("campaign_result", next(r for r in wire if r["axes"]["fault"] != "none"))
    json_keys_snapshot("campaign_summary", summary)
    json_keys_snapshot("campaign_dir", json.loads((out / "campaign.json").read_text()))
    junit = ET.parse(out / "junit.xml").getroot()
    assert junit.get("tests") == str(CI_SCENARIOS) and junit.get("failures") == "0"
    html = (out / "report.html").read_text()
    for sid in ("summary", "grid", "worst", "distributions"):
        assert f'id="{sid}"' in html
    assert "http://" not in html and "https://" not in html and "<script" not in html
    assert 'href="scenarios/s000' in html
    assert len(_table(out)) == CI_SCENARIOS
    print(f"ci.toml: {wall:.1f} s")


def test_killed_campaign_resumes_to_the_same_table(ci_run, tmp_path):
    r0, reference, _ = ci_run
    assert r0.returncode == 0
    out = tmp_path / "killed"
    proc = subprocess.Popen(_argv(str(CI), "--out", str(out)), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            cwd=REPO)
    try:
        # a result line on stdout comes after its row is in results.jsonl
        _lines_until(proc, lambda line: line.startswith("[campaign] 5/"), 120)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
        proc.stdout.close()
    kept = (out / "results.jsonl").read_text().splitlines()
    assert 5 <= len(kept) < CI_SCENARIOS
    # a kill while a row was being written leaves a torn last line: it is cut off on resume
    with (out / "results.jsonl").open("a") as fh:
        fh.write(kept[-1][: len(kept[-1]) // 2])
    r = subprocess.run(_argv(str(CI), "--out", str(out)), capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
                       cwd=REPO)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert f"{len(kept)} scenario(s) already in" in r.stdout
    assert f"{CI_SCENARIOS - len(kept)} to run" in r.stdout
    rows = (out / "results.jsonl").read_text().splitlines()
    assert len(rows) == CI_SCENARIOS and all(json.loads(line) for line in rows)
    assert _table(out) == _table(reference)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["sigterm", "sighup"])
def test_a_signal_stops_with_128_plus_n_and_keeps_what_finished(tmp_path, sig):
    out = tmp_path / "stopped"
    code, err = _stopped_after(_argv(str(CI), "--out", str(out)), "[campaign] 1/", sig, 120)
    assert code == 128 + sig, err
    assert f"stopped by {sig.name}" in err and "Traceback" not in err
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert 1 <= len(rows) < CI_SCENARIOS
    for table in ("results.csv", "summary.json", "junit.xml", "report.html"):   # no tables of a partial run
        assert not (out / table).exists(), table


def _small(path: Path, extra: str = "", matrix: str = "") -> Path:
    path.write_text(f"""schema = "eha-campaign"
version = 1
name = "small"
{extra}
[[matrix]]
road = "C"
speed_m_s = 10.0
duration_s = 1.0
seed_range = [1, 1]
supercap_initial_v = 8.95
{matrix}
""")
    return path


def test_broken_firmware_fails_the_dead_time_check(tmp_path):
    from tools.firmware.gains import CONSTANTS_FILE

    src = CONSTANTS_FILE.read_text(encoding="utf-8")
    assert "\nEM_DEAD_TICKS = 2\n" in src
    module = tmp_path / "short_dead_time.py"
    module.write_text(src.replace("\nEM_DEAD_TICKS = 2\n", "\nEM_DEAD_TICKS = 1\n"), encoding="utf-8")
    builds = '["py", "c"]' if have_gcc() else '["py"]'
    f = _small(tmp_path / "broken.toml", matrix=f'firmware = {builds}\nfirmware_constants = "{module}"')
    out = tmp_path / "out"
    r = subprocess.run(_argv(str(f), "--out", str(out)), capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 1, r.stdout[-2000:] + r.stderr[-2000:]
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == len(json.loads(builds))
    for row in rows:
        failed = [n for n, v in row["invariants"].items() if v["verdict"] == "fail"]
        assert failed == ["dead_time"], failed
        assert row["invariants"]["dead_time"]["value"] == 1
    junit = ET.parse(out / "junit.xml").getroot()
    assert junit.get("failures") == str(len(rows))
    assert "dead_time" in r.stderr or "dead_time" in r.stdout


def test_a_rough_road_at_speed_raises_only_the_injected_bits(tmp_path):
    """Road D at 30 m/s (calibrated set, seed 2), inside the sensors' full scale: the road raises
    no fault bit by itself, so an injected fault's bits (ADC stale, ADC range) are the whole fault
    word, each recovers after its window, and nothing is unexplained. The charge pulses lift the
    supercap's terminal reading above the bank through the ESR; supercap_max holds the bank."""
    from firmware_py.controller import FAULT_ADC_RANGE, FAULT_ADC_STALE
    from tools.campaign.spec import RECOVERY_LIMIT_TICKS

    f = tmp_path / "rough.toml"
    f.write_text("""schema = "eha-campaign"
version = 1
name = "rough"
[faults.adc_stale]
start_s = 1.0
window_s = 0.02
[faults.adc_out_of_range]
start_s = 1.0
window_s = 0.02
[[matrix]]
road = "D"
speed_m_s = 30.0
duration_s = 2.0
seed_range = [2, 2]
supercap_initial_v = 8.95
params = "calibrated"
faults = ["none", "adc_stale", "adc_out_of_range"]
""")
    out = tmp_path / "out"
    r = subprocess.run(_argv(str(f), "--out", str(out)), capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    rows = {row["axes"]["fault"]: row for row in map(json.loads, (out / "results.jsonl").read_text().splitlines())}
    none, stale, rng = rows["none"], rows["adc_stale"], rows["adc_out_of_range"]
    m, sm = none["metrics"], none["invariants"]["supercap_max"]
    assert m["fault_ticks"] == 0 and none["invariants"]["unexplained_faults"]["verdict"] == "pass"
    assert m["supercap_v_max"] > m["supercap_bank_v_max"]   # the ESR lift of the charge pulses
    assert sm["verdict"] == "pass" and sm["value"] == m["supercap_bank_v_max"]
    assert abs(m["supercap_bank_v_max"] - 8.95) < 0.01
    for row, bit in ((stale, FAULT_ADC_STALE), (rng, FAULT_ADC_RANGE)):
        assert row["metrics"]["fault_word"] == bit
        assert row["invariants"]["recovery"]["verdict"] == "pass"
        assert row["invariants"]["recovery"]["value"] <= RECOVERY_LIMIT_TICKS
        assert row["metrics"]["unexplained_fault_word"] == 0
    fails = {n for row in rows.values() for n, v in row["invariants"].items() if v["verdict"] == "fail"}
    assert fails == set(), fails


@pytest.mark.parametrize("extra,matrix,key", [
    ("", 'road = "F"', "matrix[1].road"),
    ("", "speed_m_s = 45.0", "matrix[1].speed_m_s"),
    ("", 'faults = "frame_drop"', "matrix[1].faults"),
    ("", "colour = 1", "matrix[1].colour"),
    ("", "seed_range = [3, 1]", "matrix[1].seed_range"),
    ("", 'policy = "skyhook"', "matrix[1].policy"),
    ("[faults.adc_stale]\nstart_s = 0.9\n", 'faults = "adc_stale"', "faults.adc_stale.start_s"),
    ("[faults.adc_stale]\nwindow_s = 0.015\n", 'faults = "adc_stale"', "faults.adc_stale.window_s"),
    ("[run]\nlogs = \"some\"\n", "", "run.logs"),
    ("[bounds]\nsigma_x_max_pct = 1\n", "", "bounds.sigma_x_max_pct"),
])
def test_a_bad_file_is_exit_2_naming_the_key(tmp_path, extra, matrix, key):
    f = tmp_path / "bad.toml"
    text = _small(f, extra).read_text()
    for line in matrix.splitlines():   # replace the default of the same key, or add it
        k = line.split("=")[0].strip()
        lines = [ln for ln in text.splitlines() if not ln.startswith(k + " ")]
        text = "\n".join(lines) + "\n" + line + "\n"
    f.write_text(text)
    r = subprocess.run(_argv(str(f), "--out", str(tmp_path / "out")), capture_output=True, text=True, timeout=60,
                       cwd=REPO)
    assert r.returncode == 2, r.stdout + r.stderr
    assert key in r.stderr and str(f) in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_dry_run_lists_the_matrix_and_runs_nothing(tmp_path):
    out = tmp_path / "out"
    r = subprocess.run(_argv(str(CI), "--out", str(out), "--dry-run"), capture_output=True, text=True, timeout=60,
                       cwd=REPO)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith(f"campaign ci: {CI_SCENARIOS} scenarios")
    assert len(lines) == 1 + CI_SCENARIOS and lines[1].startswith("s00000 inprocess/py/")
    assert not out.exists()


def test_resume_with_another_file_is_exit_2(tmp_path):
    f = _small(tmp_path / "a.toml")
    out = tmp_path / "out"
    r = subprocess.run(_argv(str(f), "--out", str(out)), capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert json.loads((out / "campaign.json").read_text())["scenarios"] == 1
    _small(f, extra='description = "another file"')
    r = subprocess.run(_argv(str(f), "--out", str(out)), capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2
    assert f"--out {out}" in r.stderr and "another campaign file" in r.stderr
    assert len((out / "results.jsonl").read_text().splitlines()) == 1


def test_a_scenario_out_of_time_is_recorded_and_the_campaign_goes_on(tmp_path):
    f = _small(tmp_path / "slow.toml", extra="[run]\ntimeout_s = 0.001\n", matrix='firmware = "py"\nfaults = "none"')
    text = f.read_text().replace("seed_range = [1, 1]", "seed_range = [1, 2]")
    f.write_text(text)
    out = tmp_path / "out"
    r = subprocess.run(_argv(str(f), "--out", str(out)), capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 1, r.stdout + r.stderr
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and len(_table(out)) == 2
    for row in rows:
        assert row["invariants"]["completed"]["verdict"] == "fail"
        assert row["error"] == "timed out after 0.001 s"
        assert 0 <= row["metrics"]["ticks_run"] < 1000   # the limit covers the set-up too


def test_two_workers_give_the_table_of_this_process(tmp_path):
    f = _small(tmp_path / "pair.toml", extra="[faults.adc_error]\nstart_s = 0.4\n",
               matrix='mode = ["inprocess", "wire"]\nfaults = ["none", "adc_error"]')
    tables = {}
    for how in ([], ["--workers", "2"]):
        out = tmp_path / ("dask" if how else "here")
        r = subprocess.run(_argv(str(f), "--out", str(out), *how), capture_output=True, text=True, timeout=180,
                           cwd=REPO)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        tables[bool(how)] = _table(out)
        assert ("LocalCluster of 2 worker processes" in r.stdout) == bool(how)
    assert len(tables[False]) == 4 and tables[True] == tables[False]


def _processes_naming(text: str) -> list[int]:
    """Pids of the processes on this machine whose command line holds `text` (read from /proc)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if text in cmdline:
                pids.append(int(entry.name))
    return pids


def test_sigint_on_workers_cancels_the_pending_calls_and_a_resume_runs_only_what_is_missing(tmp_path):
    """Ctrl-C on a campaign running on a LocalCluster: exit 130, the finished rows kept, no tables,
    no plant process of it left; the same command again runs only the scenarios not in
    results.jsonl and ends with the whole table."""
    f = _small(tmp_path / "three.toml", matrix='mode = "wire"\nfirmware = "py"\nfaults = "none"')
    f.write_text(f.read_text().replace("seed_range = [1, 1]", "seed_range = [1, 3]"))
    out = tmp_path / "out"
    code, err = _stopped_after(_argv(str(f), "--out", str(out), "--workers", "2"), "[campaign] 1/3 ", signal.SIGINT,
                               180)
    assert code == 130, err
    assert "stopped by SIGINT" in err and "Traceback" not in err
    kept = [json.loads(line)["id"] for line in (out / "results.jsonl").read_text().splitlines()]
    assert 1 <= len(kept) < 3   # the first, maybe the second; the third began only as the first ended
    assert not (out / "results.csv").exists() and not (out / "summary.json").exists()
    # the scenarios under way and the cancelled calls left no plant process behind (their plant
    # processes log into the output directory)
    assert _processes_naming(str(out)) == []
    r = subprocess.run(_argv(str(f), "--out", str(out)), capture_output=True, text=True, timeout=180, cwd=REPO)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert f"{len(kept)} scenario(s) already in" in r.stdout and f"{3 - len(kept)} to run" in r.stdout
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [row["id"] for row in rows[:len(kept)]] == kept and len({row["id"] for row in rows}) == 3
    assert len(_table(out)) == 3
