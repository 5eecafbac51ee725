"""One scenario, end to end, in whichever process runs it (this one or a Dask worker).

`run_job(job)` takes plain data (the scenario's axes, its FirmwareRef, the run settings, the
bounds, the output directory) and returns one result row, never raises for a scenario that
went wrong: a crash or a timeout is a row whose `completed` check fails.

* `inprocess`: the firmware tick against the scalar plant in this process (tools.firmware.fwsim's
  PlantHal over plant_sim.plant.ScalarPlant and the calibration's sensor model), with the
  plant process's own substep count, road and sensor seeds, so it is the wire scenario
  without the wire. Plant-side faults go through hil.plant.faults' sensor filter, the one the
  plant process uses.
* `wire`: a plant process of its own (`python -m hil.plant.server`, port 0), a lockstep
  session over the campaign's transport through hil.controller.faults.FaultTransport, the
  frame log, the plant's truth CSV and the session record in `OUT/scenarios/<id>/`; wire
  faults are switched as tools.faults.matrix.run_case switches them.

In both modes the controller sits behind a `Probe`: it applies the HAL-level faults and
records what the firmware read and wrote each tick (tools.campaign.invariants.Trace).
"""

from __future__ import annotations

import csv
import functools
import gzip
import math
import os
import shutil
import socket
import time
from pathlib import Path

from eha_common.errors import EhaError
from firmware_py.hal import ADC_CHANNELS, ADC_SUPERCAP_V, HAL_ERROR, HAL_STALE
from hil.controller.session import FIRMWARE_POLICIES
from tools.campaign import invariants
from tools.campaign.firmware import FirmwareRef, constants_of, controller
from tools.campaign.spec import PLANT_FAULTS, RunSettings, Scenario
from tools.firmware.fwsim import PlantHal

# the campaign's stop request where the scenarios run (this process, or a worker's, set by the
# executor: tools.executor.Executor.imap_calls): a signal ends the scenario under way at its
# next tick, and that scenario is not recorded (a resume runs it again)
_stop = None


class ScenarioStoppedError(EhaError):
    """The scenario under way was ended by a stop request (not recorded: a resume runs it)."""


def set_stop(request) -> None:
    global _stop
    _stop = request


class _ProbeHal:
    """The HAL the firmware sees: the real one, with the HAL-level fault applied and every read
    and write recorded."""

    def __init__(self, probe: "Probe") -> None:
        self.p = probe
        self.inner = None
        self._last = [0] * ADC_CHANNELS
        self._last_speed = 0

    def read_adc(self, counts) -> int:
        p = self.p
        st = self.inner.read_adc(counts)
        if p.active() and p.hal_fault in ("adc_stale", "adc_error"):
            if p.hal_fault == "adc_error":
                st = HAL_ERROR
            else:
                for i in range(ADC_CHANNELS):
                    counts[i] = self._last[i]
                st = HAL_STALE
        if st != HAL_ERROR:
            for i in range(ADC_CHANNELS):
                self._last[i] = counts[i]
        p.trace.adc_status.append(st)
        p.trace.supercap_count.append(int(counts[ADC_SUPERCAP_V]))
        return st

    def read_mode(self, mode) -> int:
        return self.inner.read_mode(mode)

    def read_speed(self, speed) -> int:
        p = self.p
        st = self.inner.read_speed(speed)
        if p.active() and p.hal_fault == "speed_stale":
            speed[0] = self._last_speed
            st = HAL_STALE
        elif st != HAL_ERROR:
            self._last_speed = speed[0]
        return st

    def write_digipot(self, code: int) -> None:
        self.p.trace.code.append(code)
        self.inner.write_digipot(code)

    def set_gates(self, gate_a: bool, gate_b: bool) -> None:
        self.p.trace.gate_a.append(bool(gate_a))
        self.p.trace.gate_b.append(bool(gate_b))
        self.inner.set_gates(gate_a, gate_b)


class Probe:
    """The controller under test with its HAL wrapped; the session or loop ticks this."""

    def __init__(self, ctl, hal_fault: str | None, start: int | None, window: int | None) -> None:
        self.ctl = ctl
        self.hal_fault = hal_fault
        self.start = start
        self.end = None if start is None else start + window
        self.k = 0
        self.trace = invariants.Trace()
        self._hal = _ProbeHal(self)

    def __getattr__(self, name: str):
        return getattr(self.ctl, name)   # outputs, constants, library: the controller's own

    def active(self) -> bool:
        return self.start is not None and self.start <= self.k < self.end

    def tick(self, hal) -> int:
        self._hal.inner = hal
        tr = self.trace
        n = len(tr.fault)
        try:
            fault = self.ctl.tick(self._hal)
        except Exception as exc:   # noqa: BLE001 - what the tick_clean check is for
            tr.tick_error = f"tick {self.k}: {type(exc).__name__}: {exc}"
            raise
        ctl = self.ctl
        tr.fault.append(int(fault))
        # a tick that skipped a write is a broken tick too; keep the lists aligned
        for lst, v in ((tr.code, -1), (tr.gate_a, False), (tr.gate_b, False), (tr.adc_status, HAL_ERROR),
                       (tr.supercap_count, 0)):
            while len(lst) < n + 1:
                lst.append(v)
                tr.bad_output_ticks += 1
        force = float(ctl.force_cmd_n)
        if not math.isfinite(force) or not all(math.isfinite(x) for x in ctl.estimate):
            tr.bad_output_ticks += 1
        self.k += 1
        return fault


def _check_stop(k: int, deadline: float) -> bool:
    """Raise on a stop request; True when the scenario's wall time is up (looked at every 64 ticks)."""
    if _stop is not None and _stop.requested:
        raise ScenarioStoppedError()
    return (k & 63) == 0 and time.monotonic() > deadline


#: the sensors whose range the campaign measures against the road (fs_use_<name>_pct: the
#: largest |input| of the run as a share of the sensor's full scale; 100 % or more is clipped)
FS_CHANNELS = {"sprung_acc": "sprung_acc_m_s2", "unsprung_acc": "unsprung_acc_m_s2",
               "deflection": "suspension_deflection_m", "gen_current": "generator_current_a"}


@functools.lru_cache(maxsize=16)
def _params(ref: str):
    from plant_sim.params import load_params

    return load_params(ref)


def _metrics(params, acc, fd, preg, vs) -> dict:
    import numpy as np

    from plant_sim.eha import PlantCoefficients
    from plant_sim.metrics import metrics_from_series

    if len(acc) < 2:
        return {}
    m = metrics_from_series(PlantCoefficients.from_params(params), np.asarray(acc), np.asarray(fd),
                            np.asarray(preg), np.asarray(vs)).as_dict()
    # the paper's four (eta: its eq (22) definition), then the ISO 2631-1 Wk comfort figure, the
    # band split of sigma_a and the harvested energy (plant_sim.metrics)
    return {k: float(m[k]) for k in ("sigma_a", "sigma_fd", "sigma_preg", "eta", "sigma_a_wk", "sigma_a_0_3hz",
                                     "sigma_a_3_7hz", "sigma_a_7_15hz", "sigma_a_15_50hz", "harvested_energy_j")}


def _inprocess(sc: Scenario, ref: FirmwareRef, probe: Probe, deadline: float) -> dict:
    from hil.plant.faults import PlantFaults
    from hil.plant.server import default_substeps
    from hil.wire.protocol import PlantFaultSpec
    from plant_sim.plant import ScalarPlant
    from plant_sim.road import iso8608_road
    from plant_sim.sensors import SensorModel
    params = _params(sc.params)
    ticks = sc.ticks
    # the plant process's road, sensors and substeps (hil.plant.server.PlantServer)
    road = iso8608_road(sc.road, sc.speed_m_s, ticks * 1e-3 + 1.0, 1e-3, sc.seed)
    plant = ScalarPlant(params, road, control_period_s=1e-3, substeps=default_substeps(params),
                        supercap_initial_v=sc.supercap_initial_v)
    inject = None
    if sc.fault in PLANT_FAULTS:
        pf = PlantFaults([PlantFaultSpec(PLANT_FAULTS[sc.fault], sc.fault_start_tick,
                                         sc.fault_start_tick + sc.fault_window_ticks)], seed=sc.seed)
        pf.lift_of = lambda: plant.outputs.supercap_voltage_v - plant.supercap_bank_v

        def inject(k, counts, st, sp, sst):
            c, s = pf.sensor_filter(k, list(counts), sp)
            return c, st, s, sst

    from firmware_py.controller import MODE_NAMES
    from tools.firmware.fwsim import vehicle_frames

    # the vehicle frame as the plant process sends it: the scenario's drive mode every 100 ms
    hal = _PowerStageHal(plant, SensorModel(seed=sc.seed), sc.speed_m_s, inject,
                         vehicle_frames(((0, MODE_NAMES.index(sc.drive_mode)),)))
    acc, fd, preg, vs, usc, bank = [], [], [], [], [], []
    peak = dict.fromkeys(FS_CHANNELS, 0.0)   # largest |value| of each sensor's physical input
    completed = True
    for k in range(ticks):
        if _check_stop(k, deadline):
            completed = False
            break
        try:
            probe.tick(hal)
        except Exception:   # noqa: BLE001 - recorded in the trace, the scenario ends here
            completed = False
            break
        out = hal.advance()
        acc.append(out.sprung_acc_m_s2)
        fd.append(out.tyre_dynamic_force_n)
        preg.append(out.regen_power_w)
        vs.append(out.suspension_velocity_m_s)
        usc.append(out.supercap_voltage_v)
        bank.append(plant.supercap_bank_v)
        for name, field_name in FS_CHANNELS.items():
            v = abs(getattr(out, field_name))
            if v > peak[name]:
                peak[name] = v
    metrics = _metrics(params, acc, fd, preg, vs)
    cal = hal.sensors.calibration
    for name, v in peak.items():
        lo, hi = cal.channel(name).full_scale
        metrics[f"fs_use_{name}_pct"] = 100.0 * v / min(-lo, hi)
    return {"completed": completed, "metrics": metrics,
            "supercap_v_max": max(usc) if usc else None, "supercap_v_end": usc[-1] if usc else None,
            "supercap_bank_v_max": max(bank) if bank else None, "supercap_bank_v_end": bank[-1] if bank else None,
            "wire_evidence": None, "frames_lost": None}


class _PowerStageHal(PlantHal):
    """tools.firmware.fwsim.PlantHal with the power stage's own protection instead of an assertion: a
    command with both gates on opens both (as the plant process does); the check counts it."""

    def set_gates(self, gate_a: bool, gate_b: bool) -> None:
        both = bool(gate_a) and bool(gate_b)
        self.gate_a = bool(gate_a) and not both
        self.gate_b = bool(gate_b) and not both


def _wire(sc: Scenario, ref: FirmwareRef, probe: Probe, deadline: float, run: RunSettings, sdir: Path) -> dict:
    from hil.controller.runner import read_truth
    from hil.controller.session import LockstepSession
    from hil.controller.spawn import plant_args
    from hil.wire.codec import FrameCodec
    from hil.wire.log import read_log, write_session_record
    from hil.wire.protocol import PlantFaultSpec
    from tools.faults.matrix import DELAY_PER_REPLY_TIMEOUT, WireFaultWindow, fault_cases, faulty_wire, kill_plant

    cases = {c.name: c for c in fault_cases(DELAY_PER_REPLY_TIMEOUT * run.reply_timeout_s)}
    case = cases.get(sc.fault)
    transport = case.transport if case is not None and case.transport != "slcan" else run.transport
    ticks = sc.ticks
    s = sc.fault_start_tick
    end = None if s is None else s + sc.fault_window_ticks
    truth_path = sdir / "plant_truth.csv"
    faults = []
    if sc.fault in PLANT_FAULTS:
        faults.append(PlantFaultSpec(PLANT_FAULTS[sc.fault], s, end).to_arg())
    if sc.fault == "serial_garbage_bytes":
        faults.append(PlantFaultSpec("serial_garbage", s, end).to_arg())
    codec = FrameCodec()
    log_path = sdir / "frames.blf"
    argv = plant_args(transport, ticks=ticks, seed=sc.seed, params=sc.params, road=sc.road, speed_m_s=sc.speed_m_s,
                      supercap_initial_v=sc.supercap_initial_v, truth=truth_path, faults=faults, accept_timeout_s=30.0,
                      plant_fmu=sc.plant_fmu or None, fmu_map=sc.fmu_map or None,
                      drive_mode=sc.drive_mode)
    completed = True
    with faulty_wire(argv, transport, log_path, codec) as (proc, ft, log):
        session = LockstepSession(ft, probe, codec=codec, log=log, reply_timeout_s=run.reply_timeout_s)
        window = WireFaultWindow(session, ft, s, end, case.wire if case is not None else None,
                                 kill_plant(proc) if sc.fault == "plant_process_killed" else None)
        session.start(seed=sc.seed)
        for k in range(ticks):
            if _check_stop(k, deadline):
                completed = False
                break
            window.at(k)
            try:
                session.tick()
            except Exception:   # noqa: BLE001 - an exception out of the tick: in the trace
                completed = False
                break
        rose = window.rose()
        session.stop()
    write_session_record(sdir / "session.json", {"scenario": sc.axes(), "status": "complete" if completed else
                                                 "failed", **session.record(), "plant": proc.summary})
    logged = len(read_log(log_path))
    stats = ft.stats
    metrics: dict = {}
    vmax = vend = bank_max = bank_end = None
    if truth_path.is_file():
        t = read_truth(truth_path)
        if t:
            metrics = _metrics(_params(sc.params), t["sprung_acc_m_s2"][1:], t["tyre_dynamic_force_n"][1:],
                               t["regen_power_w"][1:], t["suspension_velocity_m_s"][1:])
            vmax, vend = max(t["supercap_voltage_v"]), t["supercap_voltage_v"][-1]
            bank_max, bank_end = max(t["supercap_bank_v"]), t["supercap_bank_v"][-1]
    if vmax is None and probe.trace.supercap_count:
        # no truth (a killed plant writes none): the terminal readings the firmware had; the
        # bank's own voltage is then unknown (supercap_max n/a)
        volts = [invariants.reading_v(c) for c, st in zip(probe.trace.supercap_count, probe.trace.adc_status)
                 if st != HAL_ERROR]
        vmax = max(volts) if volts else None
    return {"completed": completed, "metrics": metrics, "supercap_v_max": vmax, "supercap_v_end": vend,
            "supercap_bank_v_max": bank_max, "supercap_bank_v_end": bank_end, "wire_evidence": rose,
            "frames_lost": stats.tx_frames + stats.rx_frames - logged}


@functools.lru_cache(maxsize=64)
def _passive(params: str, road: str, speed: float, seed: int, duration_s: float, v0: float,
             constants: str | None) -> dict:
    """The passive run of the same road (in process, Python build, no fault): the reference
    of the metric bounds."""
    sc = Scenario(0, "inprocess", road, speed, duration_s, seed, v0, params, "passive", "py", "none", None, None,
                  "designed")
    ref = FirmwareRef("py", "passive", constants, None)
    probe = Probe(controller(ref, FIRMWARE_POLICIES["passive"]), None, None, None)
    return _inprocess(sc, ref, probe, math.inf)["metrics"]


def _ratio(value: float | None, reference: float | None) -> float | None:
    if value is None or reference is None or not reference > 0:
        return None
    return 100.0 * (value - reference) / reference


def _write_trace(path: Path, tr: invariants.Trace) -> None:
    with gzip.open(path, "wt", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["tick", "adc_status", "supercap_count", "digipot_code", "gate_a", "gate_b", "fault"])
        for k, row in enumerate(zip(tr.adc_status, tr.supercap_count, tr.code, tr.gate_a, tr.gate_b, tr.fault)):
            w.writerow([k, row[0], row[1], row[2], int(row[3]), int(row[4]), row[5]])


def run_job(job: dict) -> dict | None:
    """One scenario: `job` holds `scenario` (Scenario), `firmware` (FirmwareRef), `run`
    (RunSettings), `bounds` and `out` (the campaign's output directory). Returns its row, or
    None when the campaign's stop request ended it (or came before it began): nothing to
    record, a resume runs it."""
    sc: Scenario = job["scenario"]
    ref: FirmwareRef = job["firmware"]
    run: RunSettings = job["run"]
    out = Path(job["out"])
    sdir = out / "scenarios" / sc.id
    if _stop is not None and _stop.requested:
        return None   # the campaign was stopped before this call began
    t0 = time.perf_counter()
    row = {"id": sc.id, "index": sc.index, "name": sc.name, "axes": sc.axes(), "firmware_label": ref.label}
    timing = {"wall_s": None, "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        if sdir.exists():
            shutil.rmtree(sdir)   # what a run that was stopped or killed left of this scenario
        if sc.mode == "wire":
            sdir.mkdir(parents=True)
        hal_fault = sc.fault if sc.fault in ("adc_stale", "adc_error", "speed_stale") else None
        probe = Probe(controller(ref, FIRMWARE_POLICIES[sc.policy]), hal_fault, sc.fault_start_tick,
                      sc.fault_window_ticks)
        deadline = time.monotonic() + run.timeout_s
        res = (_wire(sc, ref, probe, deadline, run, sdir) if sc.mode == "wire"
               else _inprocess(sc, ref, probe, deadline))
        timed_out = not res["completed"] and probe.trace.tick_error is None and len(probe.trace.fault) < sc.ticks
        metrics = dict(res["metrics"])
        bounds = job["bounds"]
        ratios: dict[str, float | None] = {}
        if bounds:
            ref_m = _passive(sc.params, sc.road, sc.speed_m_s, sc.seed, sc.duration_s, sc.supercap_initial_v,
                             ref.constants)
            metrics["passive_sigma_a"] = ref_m.get("sigma_a")
            metrics["passive_sigma_fd"] = ref_m.get("sigma_fd")
            ratios = {"sigma_a_vs_passive": _ratio(metrics.get("sigma_a"), ref_m.get("sigma_a")),
                      "sigma_fd_vs_passive": _ratio(metrics.get("sigma_fd"), ref_m.get("sigma_fd"))}
            metrics.update({f"{k}_pct": v for k, v in ratios.items()})
            # reported beside the bounded two: comfort as ISO 2631-1 weighs it and the harvest
            metrics["passive_sigma_a_wk"] = ref_m.get("sigma_a_wk")
            metrics["passive_harvested_energy_j"] = ref_m.get("harvested_energy_j")
            metrics["sigma_a_wk_vs_passive_pct"] = _ratio(metrics.get("sigma_a_wk"), ref_m.get("sigma_a_wk"))
            metrics["harvested_energy_vs_passive_pct"] = _ratio(metrics.get("harvested_energy_j"),
                                                                ref_m.get("harvested_energy_j"))
        inv, figs = invariants.check(
            probe.trace, fault=sc.fault, start=sc.fault_start_tick, window=sc.fault_window_ticks,
            passive_code=int(constants_of(ref).DIGIPOT_PASSIVE_CODE), supercap_max_v=res["supercap_bank_v_max"],
            wire_evidence=res["wire_evidence"], frames_lost=res["frames_lost"], completed=res["completed"],
            ratios=ratios, bounds=bounds)
        metrics.update(figs, supercap_v_max=res["supercap_v_max"], supercap_v_end=res["supercap_v_end"],
                       supercap_bank_v_max=res["supercap_bank_v_max"], supercap_bank_v_end=res["supercap_bank_v_end"],
                       frames_lost=res["frames_lost"], ticks_run=len(probe.trace.fault),
                       fault_ticks=sum(1 for f in probe.trace.fault if f))
        error = probe.trace.tick_error or (f"timed out after {run.timeout_s:g} s" if timed_out else None)
        failed = any(v["verdict"] == "fail" for v in inv.values())
        if sc.mode != "wire" and (failed or run.logs == "all"):
            sdir.mkdir(parents=True, exist_ok=True)
            _write_trace(sdir / "trace.csv.gz", probe.trace)
        row.update(metrics=metrics, invariants=inv, error=error,
                   logs=f"scenarios/{sc.id}/" if sdir.exists() else "")
    except ScenarioStoppedError:
        return None   # its plant process stopped and its log closed on the way out (_wire)
    except Exception as exc:   # noqa: BLE001 - a crashed scenario is a row, never lost
        row.update(metrics={}, invariants=invariants.crashed(f"{type(exc).__name__}: {exc}"),
                   error=f"{type(exc).__name__}: {exc}", logs=f"scenarios/{sc.id}/" if sdir.exists() else "")
    timing["wall_s"] = round(time.perf_counter() - t0, 3)
    row["timing"] = timing
    return row
