"""`eha faults --json OUT`: the fault-injection matrix over the real wire.

For each of the 12 faults: spawn the plant process (`python -m hil.plant_server`, SLCAN over
a loopback socket; serial COBS framing for the serial-garbage fault), run a lockstep session of
the firmware through a `hil.controller.faults.FaultTransport`, switch the fault on at tick S for a window
of W ticks (plant-side faults through the server's `--fault NAME@S-(S+W)`; wire faults through
the wrapper; the killed plant by SIGKILL to the pid this command started), and measure

* detected: the firmware's fault word went non-zero (which FAULT_* bits), and/or the session's
  E2E / link checks counted the fault (CRC-8 or alive-counter errors, reply timeouts, link
  errors; listed in `detected_by`);
* ticks_to_safe: first tick at or after S whose outputs are the safe state (fault word set,
  both MOSFETs off, digipot at the passive code) minus S. S is the first tick whose HAL read
  the fault can reach (the tick reading plant step S's samples, or the tick after the wire
  fault was switched on);
* recovered / recovery_ticks: the fault word back to 0 and staying 0 to the end of the run,
  counted from the first tick after the window. A killed plant or a disconnected transport
  do not come back within a session (the link is gone: it takes a new session);
* frames_lost_from_log: frames the session sent and received (the wrapper's counters) minus
  the frames the session's BLF log holds when read back with python-can. Must be 0.

Printed as a table; OUT gets the full matrix (JSON, schema "eha-faults"). Logs: one BLF per
fault under --logs (default: OUT's directory / faults).
"""

from __future__ import annotations

import os
import signal
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eha_common.errors import InputError
from firmware_py import constants as fw_constants
from firmware_py.controller import FAULT_NAMES, Controller
from hil.controller.faults import FaultTransport, WireFault
from hil.controller.session import LockstepSession, firmware_identity, new_controller
from hil.controller.spawn import PlantProcess, plant_args
from hil.host.stopping import StopRequest
from hil.transport import TransportConfig, open_transport
from hil.wire.codec import FrameCodec
from hil.wire.log import FrameLog, read_log, versions
from hil.wire.protocol import PlantFaultSpec

# The slowest detection the firmware has for a fault of this matrix is its stale rule: a sample
# may be missing FAULT_STALE_TICKS times before the next miss sets the fault, so the safe state
# comes at most FAULT_STALE_TICKS ticks after the first tick the fault reaches.
TARGET_SAFE_TICKS = fw_constants.FAULT_STALE_TICKS
# A delayed frame must miss the tick that waits for it, whatever the wall clock does: the delay
# is this many reply timeouts (the wait of one tick is bounded by the reply timeout and starts
# before the frame arrives, so no stall of either process lets a delayed frame into its own tick).
DELAY_PER_REPLY_TIMEOUT = 2.5


@dataclass(frozen=True)
class FaultCase:
    name: str
    side: str  # "wire", "plant", "kill"
    wire: WireFault | None = None
    plant: str | None = None
    transport: str = "slcan"


def fault_cases(delay_s: float) -> tuple[FaultCase, ...]:
    return (
        FaultCase("frame_drop", "wire", wire=WireFault("drop")),
        FaultCase("frame_delay", "wire", wire=WireFault("delay", delay_s=delay_s)),
        FaultCase("frame_duplicate", "wire", wire=WireFault("duplicate")),
        FaultCase("bad_crc", "wire", wire=WireFault("bad_crc")),
        FaultCase("stale_alive_counter", "wire", wire=WireFault("stale_counter")),
        FaultCase("frozen_sensor", "plant", plant="frozen_sensor"),
        FaultCase("adc_out_of_range", "plant", plant="adc_range"),
        FaultCase("invalid_speed", "plant", plant="invalid_speed"),
        FaultCase("supercap_overvoltage", "plant", plant="overvoltage"),
        FaultCase("plant_process_killed", "kill"),
        FaultCase("transport_disconnect", "wire", wire=WireFault("disconnect")),
        FaultCase("serial_garbage_bytes", "plant", plant="serial_garbage", transport="serial"),
    )


@dataclass(frozen=True)
class MatrixConfig:
    logs_dir: Path
    pre_ticks: int = 300
    window_ticks: int = 20
    post_ticks: int = 200
    seed: int = 1
    # How long a tick waits for its reply. A plant process stalled by the host (a shared machine,
    # a CI runner) looks like a lost reply; the firmware turns that into a fault only after
    # FAULT_STALE_TICKS + 1 misses in a row, i.e. a stall of 2 s here. Only the ticks of the drop
    # and delay windows wait this long.
    reply_timeout_s: float = 0.5
    delay_s: float | None = None  # None: DELAY_PER_REPLY_TIMEOUT x reply_timeout_s
    supercap_initial_v: float = 6.0
    # the firmware's generated constants (firmware_py.constants, or another module of the same
    # layout read by tools.firmware.constcheck.load_constants: a mismatch study, or a firmware made
    # deaf to a fault on purpose to see the matrix fail)
    constants: Any = fw_constants
    firmware: str = "py"   # hil.controller.session.FIRMWARE_BUILDS
    plant_fmu: str | None = None   # an FMU as the plant (the plant process's --plant-fmu, docs/fmi.md)
    fmu_map: str | None = None

    def __post_init__(self) -> None:
        if self.delay_s is not None and not self.delay_s > self.reply_timeout_s:
            raise InputError(f"delay_s {self.delay_s!r}: expected more than the reply timeout "
                             f"{self.reply_timeout_s!r} s (a shorter delay hides inside the wait)")

    @property
    def frame_delay_s(self) -> float:
        return DELAY_PER_REPLY_TIMEOUT * self.reply_timeout_s if self.delay_s is None else self.delay_s


def _bits(word: int) -> list[str]:
    return [FAULT_NAMES[i] for i in range(len(FAULT_NAMES)) if word & (1 << i)]


def _wire_evidence(session: LockstepSession, ft: FaultTransport) -> dict[str, int]:
    hal = session.hal
    inner = ft.inner.stats
    return {"e2e_crc_errors": session.stats.e2e_errors, "alive_counter_errors": hal.check_a.errors + hal.check_b.errors,
            "reply_timeouts": session.stats.reply_timeouts, "link_errors": inner.error_count,
            "late_frames": hal.late_frames,
            "session_link_events": sum(1 for e in session.fault_events if e.source != "firmware")}


class WireFaultWindow:
    """One fault's window over the ticks of a lockstep session through a FaultTransport: a
    wire fault is switched on for ticks [start, end) (`kill`: the plant process is killed at
    start instead), and the session's wire evidence is read before and after it. Call `at(k)`
    before tick k; `rose()` is the evidence that grew over the window."""

    def __init__(self, session: LockstepSession, ft: FaultTransport, start: int | None, end: int | None,
                 wire: WireFault | None, kill=None) -> None:
        self.session, self.ft, self.start, self.end, self.wire, self.kill = session, ft, start, end, wire, kill
        self.before: dict[str, int] | None = None
        self.after: dict[str, int] | None = None

    def at(self, k: int) -> None:
        if self.start is None:
            return
        # a wire fault switched on before tick k reaches the frames tick k waits for,
        # which tick k + 1 reads: switch at start - 1 so tick start is the first one reached
        if k == self.start - 1:
            self.before = _wire_evidence(self.session, self.ft)
            if self.wire is not None:
                self.ft.inject(self.wire)
            elif self.kill is not None:
                self.kill()
        if self.end is not None and k == self.end - 1 and self.wire is not None and self.wire.kind != "disconnect":
            self.ft.clear()
        if self.end is not None and k == self.end:
            self.after = _wire_evidence(self.session, self.ft)

    def rose(self) -> dict[str, int]:
        if self.before is None:
            return {}
        if self.after is None:   # stopped inside the window
            self.after = _wire_evidence(self.session, self.ft)
        return {k: self.after[k] - self.before[k] for k in self.before if self.after[k] > self.before[k]}


@contextmanager
def faulty_wire(plant_argv: list[str], transport: str, log_path: Path, codec: FrameCodec):
    """(the plant process, the link to it through a FaultTransport, the frame log), closed in
    that order however the block ends: the link, the log, then the plant process."""
    proc = PlantProcess(plant_argv)
    try:
        ft = FaultTransport(open_transport(TransportConfig(kind=transport, channel=proc.channel_for(transport))),
                            codec)
        log = FrameLog(log_path)
        try:
            yield proc, ft, log
        finally:
            ft.close()
            log.close()
    finally:
        proc.stop(10.0)


def kill_plant(proc: PlantProcess):
    """The `kill` of a window: SIGKILL to the plant process the caller started, and wait for it."""
    def kill() -> None:
        os.kill(proc.pid, signal.SIGKILL)
        proc.proc.wait(10.0)
    return kill


def run_case(case: FaultCase, cfg: MatrixConfig, progress=print, stop: StopRequest | None = None) -> dict:
    s = cfg.pre_ticks
    w = cfg.window_ticks
    if s % 10 or w % 10:
        raise InputError(f"--pre and --window must be multiples of 10 (EHA_SENSOR_B's cycle): {s}, {w}")
    end = s + w
    total = end + cfg.post_ticks
    faults = [PlantFaultSpec(case.plant, s, end).to_arg()] if case.plant is not None else []
    codec = FrameCodec()
    log_path = cfg.logs_dir / f"{case.name}.blf"
    argv = plant_args(case.transport, ticks=total, seed=cfg.seed, supercap_initial_v=cfg.supercap_initial_v,
                      faults=faults, accept_timeout_s=30.0, plant_fmu=cfg.plant_fmu, fmu_map=cfg.fmu_map)
    with faulty_wire(argv, case.transport, log_path, codec) as (proc, ft, log):
        t0 = time.perf_counter()
        ctl = Controller(constants=cfg.constants) if cfg.firmware == "py" else new_controller(cfg.firmware)
        session = LockstepSession(ft, ctl, codec=codec, log=log, reply_timeout_s=cfg.reply_timeout_s)
        trace: list[tuple[int, bool, bool, int]] = []
        window = WireFaultWindow(session, ft, s, end, case.wire, kill_plant(proc) if case.side == "kill" else None)
        session.start(seed=cfg.seed)
        for k in range(total):
            if stop is not None and stop.requested:
                session.stop_info = {"reason": stop.reason, "at_tick": k}
                break
            window.at(k)
            session.tick()
            trace.append((ctl.fault, session.hal.gate_a, session.hal.gate_b, session.hal.digipot_code))
        rose = window.rose()
        session.stop()
    wall = time.perf_counter() - t0
    logged = len(read_log(log_path))
    passive = int(cfg.constants.DIGIPOT_PASSIVE_CODE)
    completed = session.stop_info is None
    total = len(trace)

    def safe(i: int) -> bool:
        f, a, b, code = trace[i]
        return f != 0 and not a and not b and code == passive

    clean_before = all(f == 0 for f, _, _, _ in trace[s // 2:s])
    fault_word = 0
    for f, _, _, _ in trace[s:]:
        fault_word |= f
    safe_tick = next((i for i in range(s, total) if safe(i)), None)
    last_bad = max((i for i in range(total) if trace[i][0] != 0), default=None)
    recovered_at = None
    if trace and trace[-1][0] == 0:
        recovered_at = end if last_bad is None else max(end, last_bad + 1)
    detected_by = ([f"firmware:{'+'.join(_bits(fault_word))}"] if fault_word else []) + \
                  [f"session:{k}" for k in sorted(rose)]
    stats = ft.stats
    frames_session = stats.tx_frames + stats.rx_frames
    result = {
        "fault": case.name, "side": case.side, "transport": case.transport, "completed": completed,
        "injected_at_tick": s, "window_ticks": w, "cleared_at_tick": end, "ticks": total,
        "detected": bool(fault_word or rose), "detected_by": detected_by, "firmware_fault_bits": _bits(fault_word),
        "clean_before_fault": clean_before,
        "safe_tick": safe_tick, "ticks_to_safe": None if safe_tick is None else safe_tick - s,
        "recovered": recovered_at is not None, "recovery_ticks": None if recovered_at is None else recovered_at - end,
        "frames_session": frames_session, "frames_logged": logged, "frames_lost_from_log": frames_session - logged,
        "injector": ft.counts(), "wire_evidence": rose, "session_metrics": session.metrics(),
        "plant_summary": proc.summary, "plant_exit_code": proc.proc.returncode, "log": str(log_path),
        "wall_s": round(wall, 3),
    }
    progress(f"[faults] {case.name}: detected={result['detected']} ticks_to_safe={result['ticks_to_safe']} "
             f"recovered={result['recovered']} lost={result['frames_lost_from_log']} ({wall:.1f} s)")
    return result


def passed(result: dict) -> bool:
    """A fault case passes when it ran to its end, its fault was detected and the safe state
    came within TARGET_SAFE_TICKS ticks of the injection."""
    return bool(result["completed"] and result["detected"] and result["ticks_to_safe"] is not None
                and result["ticks_to_safe"] <= TARGET_SAFE_TICKS)


def run_matrix(cfg: MatrixConfig, only: list[str] | None = None, progress=print,
               stop: StopRequest | None = None) -> dict:
    """Every fault case (or those named by `only`), one plant process each. A `stop` request
    ends the case under way at its next tick and runs no further case; `"stop"` in the matrix
    says why and where, and the summary counts what ran."""
    cases = fault_cases(cfg.frame_delay_s)
    names = [c.name for c in cases]
    for n in only or ():
        if n not in names:
            raise InputError(f"--only {n!r}: expected one of {', '.join(names)}")
    firmware = firmware_identity(new_controller(cfg.firmware))   # a missing C build fails here, before any case
    if cfg.constants is not fw_constants:
        firmware["constants"] = "given (--firmware-constants)"
    cfg.logs_dir.mkdir(parents=True, exist_ok=True)
    results = []
    stop_info = None
    for c in cases:
        if only and c.name not in only:
            continue
        if stop is not None and stop.requested:
            break
        r = run_case(c, cfg, progress, stop)
        results.append(r)
        if not r["completed"]:
            stop_info = {"reason": stop.reason, "at_fault": c.name, "at_tick": r["ticks"]}
    n_det = sum(r["detected"] for r in results)
    n_safe = sum(r["ticks_to_safe"] is not None and r["ticks_to_safe"] <= TARGET_SAFE_TICKS for r in results)
    if stop is not None and stop.requested and stop_info is None:
        stop_info = {"reason": stop.reason, "at_fault": None, "at_tick": 0}
    return {
        "schema": "eha-faults", "version": 1, "versions": versions(), "firmware": firmware,
        "configuration": {"pre_ticks": cfg.pre_ticks, "window_ticks": cfg.window_ticks, "post_ticks": cfg.post_ticks,
                          "seed": cfg.seed, "reply_timeout_s": cfg.reply_timeout_s, "delay_s": cfg.frame_delay_s,
                          "supercap_initial_v": cfg.supercap_initial_v,
                          "target_safe_ticks": TARGET_SAFE_TICKS},
        "summary": {"faults": len(results), "detected": n_det, "safe_within_target": n_safe,
                    "recovered": sum(r["recovered"] for r in results),
                    "frames_lost_from_log": sum(r["frames_lost_from_log"] for r in results),
                    "passed": sum(passed(r) for r in results),
                    "failed": [r["fault"] for r in results if not passed(r)]},
        "stop": stop_info or {"reason": "completed"},
        "faults": results,
    }


def table(matrix: dict) -> str:
    rows = [f"{'fault':<22} {'wire':<6} {'detected':<8} {'safe after':>10} {'recovered':>10} {'lost':>4}  detected by"]
    for r in matrix["faults"]:
        safe = "-" if r["ticks_to_safe"] is None else f"{r['ticks_to_safe']} ticks"
        rec = f"{r['recovery_ticks']} ticks" if r["recovered"] else "no"
        rows.append(f"{r['fault']:<22} {r['transport']:<6} {'yes' if r['detected'] else 'NO':<8} {safe:>10} {rec:>10} "
                    f"{r['frames_lost_from_log']:>4}  {', '.join(r['detected_by'])}")
    s = matrix["summary"]
    rows.append(f"detected {s['detected']}/{s['faults']}, safe state within {TARGET_SAFE_TICKS} ticks "
                f"{s['safe_within_target']}/{s['faults']}, recovered {s['recovered']}/{s['faults']}, "
                f"frames lost from the logs {s['frames_lost_from_log']}")
    return "\n".join(rows)



def junit_xml(matrix: dict, only: list[str] | None = None) -> str:
    """The matrix as a JUnit XML report, so a CI server shows it as tests: one `testsuite`
    "eha-faults" in a `testsuites` root, one `testcase` per fault case (classname
    "eha.faults.<side>", name the fault, time its wall seconds). A case that did not pass
    (`passed`) carries one `failure` whose message says why; a case the run was stopped before
    is `skipped` (of those `only` names, when given)."""
    from tools.outputs.junit import JunitCase, junit_document

    ran = {r["fault"]: r for r in matrix["faults"]}
    stopped = matrix["stop"]["reason"] != "completed"
    fw = matrix.get("firmware") or {}
    props = [("firmware.build", fw.get("build")), ("firmware.build_id", fw.get("build_id")),
             ("firmware.params_hash", fw.get("params_hash")),
             *((f"configuration.{k}", v) for k, v in matrix["configuration"].items())]
    cases = []
    for c in fault_cases(matrix["configuration"]["delay_s"]):
        r = ran.get(c.name)
        if r is None and (not stopped or (only and c.name not in only)):
            continue   # --only left it out
        classname = f"eha.faults.{c.side}"
        if r is None:
            cases.append(JunitCase(classname, c.name, skipped=f"not run: the matrix was stopped by "
                                                                f"{matrix['stop']['reason']}"))
            continue
        failure = None
        if not passed(r):
            if not r["completed"]:
                why = f"stopped at tick {r['ticks']} of the case ({matrix['stop']['reason']})"
            elif not r["detected"]:
                why = "fault not detected"
            elif r["ticks_to_safe"] is None:
                why = "safe state never reached"
            else:
                why = f"safe state after {r['ticks_to_safe']} ticks, target {TARGET_SAFE_TICKS}"
            failure = (why, "FaultNotHandled",
                       f"injected at tick {r['injected_at_tick']} for {r['window_ticks']} ticks on the "
                       f"{r['transport']} link; detected by: {', '.join(r['detected_by']) or 'nothing'}; "
                       f"ticks_to_safe {r['ticks_to_safe']}; target {TARGET_SAFE_TICKS}")
        out = (f"detected={r['detected']} detected_by={','.join(r['detected_by'])} "
               f"ticks_to_safe={r['ticks_to_safe']} recovered={r['recovered']} "
               f"recovery_ticks={r['recovery_ticks']} frames_lost_from_log={r['frames_lost_from_log']} "
               f"log={r['log']}")
        cases.append(JunitCase(classname, c.name, r["wall_s"], failure, None, out))
    return junit_document("eha faults", "eha-faults", props, cases)
