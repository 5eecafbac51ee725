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
     RAM read from the object files, and what software double adds;
  7. processor in the loop (`make pil`'s image on QEMU's mps2-an386, tests/firmware_c/test_pil.py
     with the long profile): every vector file and a back-to-back stream of >= 1e5 ticks against
     firmware_py, the instructions per tick (QEMU -icount shift=0), the stack by painting beside
     -fcallgraph-info's static figure, flash and RAM of the linked image, its hash and the QEMU
     command line;
  8. MC/DC: the library built by clang-19 with the same strict flags and -fcoverage-mcdc, driven
     by the same tests (the vectors and the long back-to-back stream), llvm-cov-19's decisions
     and conditions, every condition not covered listed with its reason (MCDC_UNCOVERED).

It installs nothing (`make c-check` does, before it: gcovr is in the lock's dev extra, gcc,
cppcheck, gcc-arm-none-eabi, qemu-system-arm, clang-19, libclang-rt-19-dev and llvm-19 are
.ci/debian/c-check, installed by .ci/install-debian): a missing tool is named with
where it comes from, and the exit code is 2. Exit 1 when a figure misses its bound (mismatches,
coverage, MC/DC, analyzer, cppcheck, sanitizer, PIL), else 0.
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
LIMITS = {"line_coverage_pct": 95.0, "branch_coverage_pct": 90.0, "back_to_back_ticks": 100000,
          "pil_back_to_back_ticks": 100000, "mcdc_pct": 90.0}
PIL_TEST = REPO / "tests" / "firmware_c" / "test_pil.py"
PIL_ELF = FW / "build" / "pil" / "eha_pil.elf"
PIL_IMAGE = FW / "build" / "pil" / "eha_pil.bin"
# The clock the instruction counts are put against: a Cortex-M4F part's usual top speed (the
# STM32F405/407 datasheet, DS8626: 168 MHz), and the 25 MHz the MPS2 board's AN386 image runs at.
PIL_STATED_CLOCK_HZ = 168_000_000
PIL_BOARD_CLOCK_HZ = 25_000_000
PIL_NOTE = ("an emulator counts instructions, not cycles: QEMU models no pipeline, flash wait states or bus, so "
            "the times at a clock are at one instruction per cycle, a lower bound on the real tick")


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
    r = _run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(REPO / "tests" / "firmware_c"),
              f"--ignore={PIL_TEST}"], env=env, cwd=REPO)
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


def _static_stack(ci: Path, root: str) -> dict:
    """The deepest static stack from `root` over gcc's -fcallgraph-info=su graph: the frames of
    the translation unit's functions on the worst call path; libgcc's routines (no frame size
    in the graph) count 0, so this is a lower bound."""
    text = ci.read_text(encoding="utf-8")
    frames: dict[str, int] = {}
    for m in re.finditer(r'node: \{ title: "([^"]+)" label: "([^"]*)"', text):
        b = re.search(r"\\n(\d+) bytes \((?:static|dynamic[^)]*)\)", m.group(2))
        frames[m.group(1).rsplit(":", 1)[-1]] = int(b.group(1)) if b else 0
    calls: dict[str, set[str]] = {}
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
        calls.setdefault(m.group(1).rsplit(":", 1)[-1], set()).add(m.group(2).rsplit(":", 1)[-1])

    def deepest(f: str, seen: tuple[str, ...]) -> tuple[int, list[str]]:
        best = (0, [])
        for g in sorted(calls.get(f, ())):
            if g not in seen:
                d, path = deepest(g, (*seen, g))
                if d > best[0]:
                    best = (d, path)
        return frames.get(f, 0) + best[0], [f, *best[1]]

    total, path = deepest(root, (root,))
    return {"bytes": total, "path": " -> ".join(f"{f} ({frames.get(f, 0)})" for f in path)}


def pil(cflags: list[str], report: dict) -> None:
    """The PIL replay on QEMU's mps2-an386 (tests/firmware_c/test_pil.py, long profile) and the
    image's cost: instructions and stack per tick, flash and RAM."""
    out = BUILD / "pil"
    out.mkdir(parents=True, exist_ok=True)
    stats = out / "stats.json"
    stats.unlink(missing_ok=True)
    env = dict(os.environ, EHA_B2B_PROFILE="c-check", EHA_C_CHECK_STATS=str(stats), EHA_REQUIRE_PIL="1")
    t0 = time.perf_counter()
    r = _run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(PIL_TEST)], env=env, cwd=REPO)
    report["tests_pil"] = {"exit_code": r.returncode, "seconds": round(time.perf_counter() - t0, 1),
                           "summary": (r.stdout.strip().splitlines() or [""])[-1]}
    if not stats.is_file():
        raise SystemExit(f"c-check: tests/firmware_c/test_pil.py wrote no counts:\n{r.stdout}\n{r.stderr}")
    st = json.loads(stats.read_text(encoding="utf-8"))
    for key in ("pil_vectors_files", "pil_vectors_ticks", "pil_vectors_mismatched_ticks", "pil_back_to_back_examples",
                "pil_back_to_back_ticks", "pil_back_to_back_mismatched_ticks", "pil_first_difference",
                "pil_stack_bytes_max"):
        report[key] = st.get(key)
    ins = sorted(st.get("pil_instructions") or [0])
    report["pil_instructions_per_tick_max"] = ins[-1]
    report["pil_instructions_per_tick_median"] = ins[len(ins) // 2]
    report["pil_instructions_per_tick_min"] = ins[0]
    report["pil_instructions_method"] = (
        "QEMU -icount shift=0 (1 ns of virtual time per instruction); the image reads its CMSDK timer 0 (25 MHz of "
        "virtual time, 40 instructions a count) before and after eha_step, less the cost of one reading; over "
        f"every tick of the {report['pil_vectors_files']} vector files; good to 40 instructions")
    import hashlib

    from hil.controller import pil as pil_host
    report["pil_image"] = str(PIL_IMAGE.relative_to(REPO))
    report["pil_image_sha256"] = hashlib.sha256(PIL_IMAGE.read_bytes()).hexdigest()
    report["pil_qemu_command"] = shlex.join(pil_host.qemu_command(PIL_IMAGE.relative_to(REPO), 0)).replace(
        "port=0", "port=<the host's listener>")
    report["pil_fpscr"] = "0x00000000: RMode round to nearest, FZ 0, DN 0 (firmware_c/pil/startup.c)"
    # the static stack of the tick: the same compile as the image's, with gcc's call graph
    gcc = shutil.which("arm-none-eabi-gcc") or "arm-none-eabi-gcc"
    target = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-O2", "-ffreestanding",
              "-fno-unwind-tables", "-fno-asynchronous-unwind-tables", "-ffunction-sections", "-fdata-sections"]
    obj = out / "eha_controller.o"
    _check(_run([gcc, *cflags, *target, f"-I{FW}", "-fstack-usage", "-fcallgraph-info=su", "-c", "-o", str(obj),
                 str(SOURCE)]), "arm call graph")
    static = _static_stack(out / "eha_controller.ci", "eha_step")
    report["pil_stack_bytes_static"] = static["bytes"]
    report["pil_stack_static_path"] = static["path"]
    report["pil_stack_method"] = (
        "painted: the image fills its stack below the step's caller with a pattern before eha_step and finds the "
        "lowest word changed after it (libgcc's routines included; a frame reserved and never written is not "
        "seen); static: gcc -fstack-usage / -fcallgraph-info=su over the worst call path of eha_step, libgcc's "
        "routines counted 0 (a lower bound)")
    size_exe = shutil.which("arm-none-eabi-size") or "arm-none-eabi-size"
    sec = _sizes(size_exe, PIL_ELF)
    report["pil_sections_bytes"] = {k: v for k, v in sec.items() if not k.startswith((".debug", ".ARM.attributes"))}
    report["pil_flash_bytes"] = sum(v for k, v in sec.items() if k in (".vectors", ".text", ".rodata", ".ARM.exidx",
                                                                        ".data"))
    report["pil_ram_bytes"] = sum(v for k, v in sec.items() if k in (".data", ".bss", ".stack"))
    report["pil_ram_bytes_without_stack"] = sum(v for k, v in sec.items() if k in (".data", ".bss"))
    report["pil_image_bytes"] = PIL_IMAGE.stat().st_size
    period_s = 1e-3
    for name, hz in (("stated", PIL_STATED_CLOCK_HZ), ("board", PIL_BOARD_CLOCK_HZ)):
        report[f"pil_tick_us_max_at_{name}_clock"] = round(ins[-1] / hz * 1e6, 1)
        report[f"pil_period_fraction_max_at_{name}_clock"] = round(ins[-1] / hz / period_s, 4)
    report["pil_stated_clock_hz"] = PIL_STATED_CLOCK_HZ
    report["pil_board_clock_hz"] = PIL_BOARD_CLOCK_HZ
    report["pil_note"] = PIL_NOTE


# MC/DC conditions the tests cannot cover, each with its reason (docs/firmware-arithmetic.md,
# "Coverage that cannot be reached"): keyed by the function and the condition's source text.
MCDC_UNCOVERED: dict[tuple[str, str], str] = {
    ("fault_manager", "(gates & GATE_B) == 0u"):
        "the interlock's both-gates case: the energy manager never asks for both gates, so GATE_B is never set "
        "where GATE_A is",
}


def _function_at(lines: list[str], line: int) -> str:
    for i in range(line - 1, -1, -1):
        m = re.match(r"^(?:static )?[\w ]+?\b(\w+)\(", lines[i])
        if m and not lines[i].startswith((" ", "\t", "}")):
            return m.group(1)
    return "?"


def mcdc(cflags: list[str], report: dict) -> None:
    """MC/DC of the clang-19 build under the same tests as the coverage run (the long profile)."""
    clang = shutil.which("clang-19")
    profdata = shutil.which("llvm-profdata-19")
    cov = shutil.which("llvm-cov-19")
    missing = [f"{n} (Debian package {p})" for n, p, w in (("clang-19", "clang-19", clang), ("llvm-profdata-19",
               "llvm-19", profdata), ("llvm-cov-19", "llvm-19", cov)) if w is None]
    if missing:
        raise SystemExit(f"c-check: missing {'; '.join(missing)}: .ci/install-debian c-check")
    d = BUILD / "mcdc"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    lib = d / "libeha_fw.so"
    flags = ["-O0", "-fPIC", "-shared", "-fprofile-instr-generate", "-fcoverage-mapping", "-fcoverage-mcdc"]
    r = _run([clang, *cflags, *flags, "-o", str(lib), str(SOURCE)])
    if r.returncode != 0 and "libclang_rt.profile" in r.stderr:
        raise SystemExit("c-check: clang-19's profile runtime is missing (Debian package libclang-rt-19-dev)")
    _check(r, "clang-19 MC/DC build")
    env = dict(os.environ, EHA_FIRMWARE_C_LIB=str(lib), EHA_B2B_PROFILE="c-check",
               LLVM_PROFILE_FILE=str(d / "run-%p.profraw"))
    t0 = time.perf_counter()
    r = _run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(REPO / "tests" / "firmware_c"),
              f"--ignore={PIL_TEST}", f"--ignore={REPO / 'tests' / 'firmware_c' / 'test_c_sanitizer.py'}"],
             env=env, cwd=REPO)
    report["tests_mcdc"] = {"compiler": _run([clang, "--version"]).stdout.splitlines()[0], "exit_code": r.returncode,
                            "seconds": round(time.perf_counter() - t0, 1),
                            "summary": (r.stdout.strip().splitlines() or [""])[-1]}
    raws = sorted(d.glob("run-*.profraw"))
    if not raws:
        raise SystemExit(f"c-check: the MC/DC run wrote no profile:\n{r.stdout}\n{r.stderr}")
    merged = d / "merged.profdata"
    _check(_run([profdata, "merge", "-sparse", "-o", str(merged), *map(str, raws)]), "llvm-profdata merge")
    ex = _run([cov, "export", "-format=text", "-instr-profile", str(merged), str(lib), str(SOURCE)])
    _check(ex, "llvm-cov export")
    data = json.loads(ex.stdout)["data"][0]
    src = SOURCE.read_text(encoding="utf-8").splitlines()
    decisions = 0
    conditions = 0
    covered = 0
    uncovered = []
    for f in data["files"]:
        if Path(f["filename"]).name != SOURCE.name:
            continue
        for rec in f.get("mcdc_records", []):
            line, col, _eline, _ecol = rec[0], rec[1], rec[2], rec[3]
            flags_ = rec[-1] if isinstance(rec[-1], list) else []
            decisions += 1
            conditions += len(flags_)
            covered += sum(1 for x in flags_ if x)
            if not all(flags_):
                uncovered.append((line, col, flags_))
    show = _run([cov, "show", "--show-mcdc", "-instr-profile", str(merged), str(lib), str(SOURCE)])
    _check(show, "llvm-cov show --show-mcdc")
    listed = []
    unexplained = []
    for line, col, flags_ in uncovered:
        spans = _condition_spans(show.stdout, line, col)
        fn = _function_at(src, line)
        for i, ok in enumerate(flags_):
            if ok:
                continue
            text = _span_text(src, spans[i]) if i < len(spans) else f"condition {i + 1}"
            why = MCDC_UNCOVERED.get((fn, text))
            entry = {"function": fn, "decision": f"{line}:{col}", "condition": f"C{i + 1}",
                     "text": text, "at": f"{spans[i][0]}:{spans[i][1]}" if i < len(spans) else None,
                     "reason": why}
            listed.append(entry)
            if why is None:
                unexplained.append(f"{fn} {line}:{col} C{i + 1} {text!r}")
    report["mcdc_decisions"] = decisions
    report["mcdc_conditions"] = conditions
    report["mcdc_conditions_covered"] = covered
    report["mcdc_pct"] = round(100.0 * covered / conditions, 2) if conditions else 0.0
    report["mcdc_uncovered_conditions"] = listed
    report["mcdc_unexplained"] = unexplained


def _condition_spans(show: str, line: int, col: int) -> list[tuple[int, int]]:
    """The conditions' (line, column) of the decision at line:col in llvm-cov show --show-mcdc."""
    m = re.search(rf"MC/DC Decision Region \({line}:{col}\) to .*?\n(.*?)Executed MC/DC Test Vectors", show, re.S)
    if not m:
        return []
    return [(int(a), int(b)) for a, b in re.findall(r"Condition C\d+ --> \((\d+):(\d+)\)", m.group(1))]


def _span_text(src: list[str], at: tuple[int, int]) -> str:
    """The condition's text from its start to the next && or || (or the decision's end)."""
    line, col = at
    text = src[line - 1][col - 1:]
    depth = 0
    for i, ch in enumerate(text):
        if ch == "(":
            depth += 1
        elif ch == ")":
            if depth == 0:
                return text[:i].strip()
            depth -= 1
        elif depth == 0 and (text.startswith("&&", i) or text.startswith("||", i) or ch in "?;"):
            return text[:i].strip()
    return text.strip()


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
    mcdc(cflags, report)
    pil(shlex.split(args.cflags), report)
    failures = []
    for key in ("vectors_mismatched_ticks", "back_to_back_mismatched_ticks", "closed_loop_mismatched_ticks",
                "analyzer_warnings", "cppcheck_findings", "sanitizer_reports", "pil_vectors_mismatched_ticks",
                "pil_back_to_back_mismatched_ticks"):
        if report.get(key, 1) != 0:
            failures.append(f"{key} = {report.get(key)}")
    for key, lim in LIMITS.items():
        if report.get(key, 0) < lim:
            failures.append(f"{key} = {report.get(key)} < {lim}")
    if report["vectors_files"] != len(VECTORS):
        failures.append(f"vectors_files = {report['vectors_files']}, {len(VECTORS)} committed")
    if report["tests_firmware_c"]["exit_code"] != 0:
        failures.append(f"tests/firmware_c: {report['tests_firmware_c']['summary']}")
    if report["pil_vectors_files"] != len(VECTORS):
        failures.append(f"pil_vectors_files = {report['pil_vectors_files']}, {len(VECTORS)} committed")
    for key in ("tests_pil", "tests_mcdc"):
        if report[key]["exit_code"] != 0:
            failures.append(f"{key}: {report[key]['summary']}")
    if report["mcdc_unexplained"]:
        failures.append(f"MC/DC conditions not covered and without a reason (MCDC_UNCOVERED): "
                        f"{report['mcdc_unexplained']}")
    report["failures"] = failures
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    for key in ("vectors_files", "vectors_ticks", "vectors_mismatched_ticks", "back_to_back_ticks",
                "back_to_back_mismatched_ticks", "closed_loop_ticks", "line_coverage_pct", "branch_coverage_pct",
                "analyzer_warnings", "cppcheck_findings", "sanitizer_reports", "tick_c_us_median",
                "tick_c_binding_us_median", "mcdc_decisions", "mcdc_conditions", "mcdc_conditions_covered", "mcdc_pct",
                "pil_vectors_files", "pil_vectors_ticks", "pil_vectors_mismatched_ticks", "pil_back_to_back_ticks",
                "pil_back_to_back_mismatched_ticks", "pil_first_difference", "pil_instructions_per_tick_max",
                "pil_instructions_per_tick_median", "pil_stack_bytes_max", "pil_stack_bytes_static",
                "pil_flash_bytes", "pil_ram_bytes", "pil_tick_us_max_at_stated_clock", "pil_image_sha256"):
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
