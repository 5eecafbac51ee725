"""`make c-check`: the full checks of the C build of the firmware, into one JSON file.

    python -m tools.c_check --cc gcc --cflags "<the Makefile's FW_CFLAGS>" --out out/c_check.json

  1. coverage build (gcc --coverage) of the library; tests/firmware_c run against it with the
     long back-to-back profile (EHA_B2B_PROFILE=c-check, >= 1e5 ticks): the vector replay,
     the back-to-back counts and gcovr's line and branch coverage, the uncovered lines listed;
  2. the sanitizer replay (-fsanitize=address,undefined) of the vectors and of random inputs,
     its reports counted;
  3. gcc -fanalyzer on the firmware source, its warnings counted;
  4. cppcheck (warning, style, performance, portability) and its MISRA C 2012 addon when the
     installed cppcheck has it; the addon's findings of the advisory rules this code deviates
     from on purpose (docs/firmware-arithmetic.md) are listed apart, any other is a finding;
  5. the tick's cost: the C tick in a native loop and one call through the ctypes binding;
  6. when arm-none-eabi-gcc is installed: the same source for a Cortex-M4F at -Os, flash and
     RAM read from the object files, and what software double adds.

It installs nothing (`make c-check` does, before it: gcovr is in the lock's dev extra, gcc and
cppcheck are .ci/debian/c-check, installed by .ci/install-debian): a missing tool is named with
where it comes from, and the exit code is 2. Exit 1 when a figure misses its bound (mismatches,
coverage, analyzer, cppcheck, sanitizer), else 0.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FW = REPO / "firmware_c"
SOURCE = FW / "eha_controller.c"
REPLAY = FW / "host" / "eha_replay.c"
BUILD = FW / "build" / "c_check"
VECTORS = sorted((REPO / "tests" / "firmware" / "golden" / "vectors").glob("*.csv"))

# MISRA C 2012 advisory rules the code deviates from on purpose (docs/firmware-arithmetic.md)
MISRA_DEVIATIONS = {
    "2.3": "the compile-time checks of the generated constants are typedefs nobody uses",
    "2.5": "the generated header defines every constant of the design, the tick uses most",
    "8.7": "eha_reset is API (the binding and a platform call it) though eha_init calls it too",
    "8.9": "the generated gain table and calibration stay at file scope, where a reviewer finds them",
    "12.1": "precedence of * over + and of comparisons over && is left implicit, as in the Python",
    "15.5": "early returns where the Python tick returns or raises, so both read alike",
    "20.10": "## builds the name of each compile-time check",
}
LIMITS = {"line_coverage_pct": 95.0, "branch_coverage_pct": 90.0, "back_to_back_ticks": 100000}


def _which(name: str, package: str, missing: list[str]) -> str | None:
    path = shutil.which(name) or (shutil.which(name, path=str(Path(sys.executable).parent)))
    if path is None:
        missing.append(f"{name} (install {package})")
    return path


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, **kw)


def _check(r: subprocess.CompletedProcess, what: str) -> None:
    if r.returncode != 0:
        raise SystemExit(f"c-check: {what} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")


def coverage_and_back_to_back(cc: str, cflags: list[str], gcovr: str, report: dict) -> None:
    cov = BUILD / "cov"
    shutil.rmtree(cov, ignore_errors=True)
    cov.mkdir(parents=True)
    obj = cov / "eha_controller.o"
    _check(_run([cc, *cflags, "-O0", "--coverage", "-fPIC", "-c", "-o", str(obj), str(SOURCE)]), "coverage compile")
    lib = cov / "libeha_fw.so"
    _check(_run([cc, "-shared", "--coverage", "-o", str(lib), str(obj)]), "coverage link")
    stats = cov / "stats.json"
    env = dict(os.environ, EHA_FIRMWARE_C_LIB=str(lib), EHA_B2B_PROFILE="c-check", EHA_C_CHECK_STATS=str(stats))
    t0 = time.perf_counter()
    r = _run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(REPO / "tests" / "firmware_c")],
             env=env, cwd=REPO)
    report["tests_firmware_c"] = {"exit_code": r.returncode, "seconds": round(time.perf_counter() - t0, 1),
                                  "summary": (r.stdout.strip().splitlines() or [""])[-1]}
    if not stats.is_file():
        raise SystemExit(f"c-check: tests/firmware_c wrote no counts:\n{r.stdout}\n{r.stderr}")
    report.update(json.loads(stats.read_text(encoding="utf-8")))
    summary = cov / "summary.json"
    detail = cov / "detail.json"
    _check(_run([gcovr, "--root", str(REPO), "--object-directory", str(cov), "--filter", str(SOURCE),
                 "--json-summary", str(summary), "--json", str(detail)], cwd=REPO), "gcovr")
    s = json.loads(summary.read_text(encoding="utf-8"))
    report["line_coverage_pct"] = round(float(s["line_percent"]), 2)
    report["branch_coverage_pct"] = round(float(s["branch_percent"]), 2)
    report["lines_covered"] = f"{s['line_covered']}/{s['line_total']}"
    report["branches_covered"] = f"{s['branch_covered']}/{s['branch_total']}"
    d = json.loads(detail.read_text(encoding="utf-8"))
    src_lines = SOURCE.read_text(encoding="utf-8").splitlines()
    uncovered, partial = [], []
    for f in d["files"]:
        for ln in f["lines"]:
            no = ln["line_number"]
            text = src_lines[no - 1].strip()
            if ln["count"] == 0 and not ln.get("gcovr/noncode", False):
                uncovered.append(f"{no}: {text}")
            else:
                missed = sum(1 for b in ln.get("branches", []) if b["count"] == 0)
                if missed:
                    partial.append(f"{no}: {missed} of {len(ln['branches'])} branches never taken: {text}")
    report["uncovered_lines"] = uncovered
    report["partially_covered_branches"] = partial


def sanitizer(cc: str, cflags: list[str], report: dict) -> None:
    exe = BUILD / "eha_replay_asan"
    BUILD.mkdir(parents=True, exist_ok=True)
    _check(_run([cc, *cflags, "-D_POSIX_C_SOURCE=199309L", "-O1", "-g", "-fno-omit-frame-pointer",
                 "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-o", str(exe), str(SOURCE),
                 str(REPLAY)]), "sanitizer build")
    runs = [[str(v) for v in VECTORS]] + [["--random", "500000", str(seed)] for seed in (11, 12, 13, 14)]
    reports = 0
    ticks = 0
    for args in runs:
        r = _run([str(exe), *args], timeout=600)
        reports += len(re.findall(r"runtime error|ERROR: AddressSanitizer|ERROR: LeakSanitizer", r.stderr))
        if r.returncode != 0 and reports == 0:
            reports += 1
        ticks += sum(int(m) for m in re.findall(r" (\d+) \d+$", r.stdout, re.M)) if args[0] != "--random" \
            else int(args[1])
    report["sanitizer_reports"] = reports
    report["sanitizer_ticks"] = ticks


def analyzer(cc: str, cflags: list[str], report: dict) -> None:
    flags = [f for f in cflags if f != "-Werror"]
    r = _run([cc, *flags, "-fanalyzer", "-O1", "-c", "-o", os.devnull, str(SOURCE)])
    warnings = [ln for ln in r.stderr.splitlines() if ": warning:" in ln]
    if r.returncode != 0 and not warnings:
        _check(r, "gcc -fanalyzer")
    report["analyzer_warnings"] = len(warnings)
    report["analyzer_messages"] = warnings


def cppcheck(exe: str, report: dict) -> None:
    base = [exe, "--std=c99", "--inline-suppr", "--quiet", f"-I{FW}",
            "--template={file}:{line}:{severity}:{id}:{message}"]
    r = _run([*base, "--enable=warning,style,performance,portability", str(SOURCE)])
    findings = [ln for ln in r.stderr.splitlines() if ln.strip()]
    version = _run([exe, "--version"]).stdout.strip()
    report["cppcheck_version"] = version
    misra_addon = None
    for d in (Path(exe).resolve().parent.parent / "share" / "cppcheck" / "addons",
              Path("/usr/lib/x86_64-linux-gnu/cppcheck/addons"), Path("/usr/share/cppcheck/addons")):
        if (d / "misra.py").is_file():
            misra_addon = d / "misra.py"
            break
    if misra_addon is not None:
        checked = sorted(set(re.findall(r"def misra_(\d+)_(\d+)\(", misra_addon.read_text(encoding="utf-8"))),
                         key=lambda t: (int(t[0]), int(t[1])))
        r = _run([*base, "--addon=misra", str(SOURCE)])
        by_rule: dict[str, int] = {}
        for ln in r.stderr.splitlines():
            m = re.search(r"misra-c2012-(\d+\.\d+)", ln)
            if m:
                rule = m.group(1)
                if rule in MISRA_DEVIATIONS:
                    by_rule[rule] = by_rule.get(rule, 0) + 1
                else:
                    findings.append(ln)
        report["misra_addon"] = str(misra_addon)
        report["misra_rules_checked"] = [f"{a}.{b}" for a, b in checked]
        report["misra_deviations"] = {r_: {"findings": n, "why": MISRA_DEVIATIONS[r_]}
                                      for r_, n in sorted(by_rule.items())}
    else:
        report["misra_addon"] = "not in this cppcheck installation"
    report["cppcheck_findings"] = len(findings)
    report["cppcheck_messages"] = findings


def tick_cost(cc: str, cflags: list[str], report: dict) -> None:
    exe = BUILD / "eha_replay"
    BUILD.mkdir(parents=True, exist_ok=True)
    _check(_run([cc, *cflags, "-D_POSIX_C_SOURCE=199309L", "-O2", "-o", str(exe), str(SOURCE), str(REPLAY)]),
           "replay build")
    stream = REPO / "tests" / "firmware" / "golden" / "vectors" / "c_road_20ms_lqg.csv"
    r = _run([str(exe), "--time", "40", str(stream)])
    _check(r, "native tick timing")
    m = re.search(r"median_ns (\d+) p99_ns (\d+) loop_mean_ns ([\d.]+)", r.stdout)
    report["tick_c_us_median"] = int(m.group(1)) / 1000.0
    report["tick_c_us_p99"] = int(m.group(2)) / 1000.0
    report["tick_c_loop_mean_us"] = float(m.group(3)) / 1000.0
    code = ("import time, statistics\nfrom firmware_c import Controller\n"
            "from tools.firmware.export import read_vectors\n"
            f"meta, rows = read_vectors({str(stream)!r})\nins = [(r[1], r[2:7], r[7], r[8]) for r in rows]\n"
            "from array import array\nins = [(a, array('H', c), s, v) for a, c, s, v in ins]\nout = []\n"
            "clock = time.perf_counter_ns\nfor rep in range(10):\n    ctl = Controller(0)\n    step = ctl.step\n"
            "    for a, c, s, v in ins:\n        t0 = clock(); step(a, c, s, v); out.append(clock() - t0)\n"
            "print(statistics.median(out) / 1000.0)\n")
    env = dict(os.environ, EHA_FIRMWARE_C_LIB=str(FW / "build" / "libeha_fw.so"))
    r = _run([sys.executable, "-c", code], cwd=REPO, env=env)
    _check(r, "binding tick timing")
    report["tick_c_binding_us_median"] = round(float(r.stdout.strip()), 2)


def _sizes(size_exe: str, path: Path) -> dict[str, int]:
    r = _run([size_exe, "-A", str(path)])
    _check(r, "arm size")
    out: dict[str, int] = {}
    for ln in r.stdout.splitlines():
        parts = ln.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            out[parts[0]] = out.get(parts[0], 0) + int(parts[1])
    return out


def arm(cflags: list[str], report: dict) -> None:
    gcc = shutil.which("arm-none-eabi-gcc")
    if gcc is None:
        report["arm"] = {"skipped": "arm-none-eabi-gcc not installed (Debian package gcc-arm-none-eabi)"}
        return
    size_exe = shutil.which("arm-none-eabi-size") or "arm-none-eabi-size"
    nm = shutil.which("arm-none-eabi-nm") or "arm-none-eabi-nm"
    out = BUILD / "arm"
    out.mkdir(parents=True, exist_ok=True)
    target = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-Os", "-ffreestanding",
              "-ffunction-sections", "-fdata-sections"]
    obj = out / "eha_controller.o"
    _check(_run([gcc, *cflags, *target, "-c", "-o", str(obj), str(SOURCE)]), "arm compile")
    inst_c = out / "instance.c"
    inst_c.write_text('#include "eha_controller.h"\neha_controller_t eha_instance;\n', encoding="utf-8")
    inst = out / "instance.o"
    _check(_run([gcc, *cflags, *target, f"-I{FW}", "-c", "-o", str(inst), str(inst_c)]), "arm instance")
    s = _sizes(size_exe, obj)
    flash = sum(v for k, v in s.items() if k.startswith((".text", ".rodata", ".data")))
    ram = sum(v for k, v in s.items() if k.startswith((".data", ".bss")))
    state = sum(v for k, v in _sizes(size_exe, inst).items() if k.startswith((".bss", ".data", "COMMON")))
    undefined = _run([nm, "-u", str(obj)]).stdout.split()
    soft = sorted({u for u in undefined if u.startswith("__aeabi_") or u.startswith("__")})
    # linked against libgcc alone (no C library): the soft-double routines the tick pulls in
    elf = out / "eha.elf"
    r = _run([gcc, *target, "-nostdlib", "-Wl,--gc-sections", "-Wl,--entry=eha_step", "-Wl,-u,eha_init",
              "-Wl,-u,eha_reset", "-Wl,-u,eha_law", "-Wl,-u,eha_internal_fault", "-o", str(elf), str(obj), "-lgcc"])
    linked = None
    if r.returncode == 0:
        ls = _sizes(size_exe, elf)
        linked = sum(v for k, v in ls.items() if k.startswith((".text", ".rodata", ".data")))
    report["arm"] = {
        "compiler": _run([gcc, "--version"]).stdout.splitlines()[0],
        "flags": " ".join(target),
        "sections_bytes": s,
        "flash_bytes": flash,
        "ram_bytes_static": ram,
        "controller_state_bytes": state,
        "soft_double_calls": soft,
        "flash_bytes_linked_with_libgcc": linked,
        "libgcc_soft_double_bytes": (linked - flash) if linked is not None else None,
        "link_error": None if r.returncode == 0 else r.stderr.strip()[-400:],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.c_check", description=__doc__.splitlines()[0])
    p.add_argument("--cc", default="gcc")
    p.add_argument("--cflags", required=True, help="the strict flags of the Makefile (FW_CFLAGS)")
    p.add_argument("--out", default="out/c_check.json")
    args = p.parse_args(argv)
    missing: list[str] = []
    cc = _which(args.cc, "Debian package gcc: .ci/install-debian c-check", missing)
    gcovr = _which("gcovr", "the lock's dev extra: make venv", missing)
    cpp = _which("cppcheck", "Debian package cppcheck: .ci/install-debian c-check", missing)
    if missing:
        print("c-check: missing " + "; ".join(missing), file=sys.stderr)
        return 2
    cflags = shlex.split(args.cflags) + [f"-I{FW}"]
    report: dict = {"cflags": args.cflags, "compiler": _run([cc, "--version"]).stdout.splitlines()[0]}
    coverage_and_back_to_back(cc, cflags, gcovr, report)
    sanitizer(cc, cflags, report)
    analyzer(cc, cflags, report)
    cppcheck(cpp, report)
    tick_cost(cc, cflags, report)
    arm(shlex.split(args.cflags), report)
    failures = []
    for key in ("vectors_mismatched_ticks", "back_to_back_mismatched_ticks", "closed_loop_mismatched_ticks",
                "analyzer_warnings", "cppcheck_findings", "sanitizer_reports"):
        if report.get(key, 1) != 0:
            failures.append(f"{key} = {report.get(key)}")
    for key, lim in LIMITS.items():
        if report.get(key, 0) < lim:
            failures.append(f"{key} = {report.get(key)} < {lim}")
    if report["vectors_files"] != len(VECTORS):
        failures.append(f"vectors_files = {report['vectors_files']}, {len(VECTORS)} committed")
    if report["tests_firmware_c"]["exit_code"] != 0:
        failures.append(f"tests/firmware_c: {report['tests_firmware_c']['summary']}")
    report["failures"] = failures
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    for key in ("vectors_files", "vectors_ticks", "vectors_mismatched_ticks", "back_to_back_ticks",
                "back_to_back_mismatched_ticks", "closed_loop_ticks", "line_coverage_pct", "branch_coverage_pct",
                "analyzer_warnings", "cppcheck_findings", "sanitizer_reports", "tick_c_us_median",
                "tick_c_binding_us_median"):
        print(f"{key}: {report.get(key)}")
    if "flash_bytes" in report["arm"]:
        print(f"arm flash_bytes: {report['arm']['flash_bytes']}, controller_state_bytes: "
              f"{report['arm']['controller_state_bytes']}, with libgcc: "
              f"{report['arm']['flash_bytes_linked_with_libgcc']}")
    print(f"wrote {out}")
    for f in failures:
        print(f"c-check: {f}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
