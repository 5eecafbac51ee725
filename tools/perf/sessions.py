"""`make bench` figures of the HIL wire (tools.perf imports this module).

* `lockstep_realtime_factor`: simulated seconds per wall second of a lockstep session over
  the SLCAN socket against the plant in its own process (hil.throughput.measure_lockstep;
  target >= 5), the best of LOCKSTEP_RUNS runs (timeit's rule: the slower runs are the
  machine's other work), with `_median` and `_worst` of the runs and the per-tick split of
  the best beside it;
* `lockstep_loaded_realtime_factor_median` (target >= 3; `_best`, `_worst` beside it): the same
  runs while the bench keeps one CPU-bound process of its own busy beside them (a 2-core host
  then has three runnable processes); and `lockstep_wait_<mode>_<idle|loaded>_median` for
  each way of waiting of hil.host.pollwait (adaptive, the default; poll; block), side by side
  in one run: the figures the default was chosen from;
* `realtime_p99_jitter_us`, `realtime_overrun_pct` (targets <= 200 us, <= 0.1 %): a 10 s
  RealtimeSession against `python -m hil.plant_server --mode realtime` over the SLCAN socket
  (the rig's code path), with p50 / max and the controller's CPU per tick beside them, both
  processes at SCHED_FIFO priority RT_PRIORITY on a CPU each (how a HIL host runs them;
  `realtime_sched_fifo` is 1 when the kernel granted it, 0 when it refused and the run was
  time-shared); beside it the same under the default policy as `realtime_sched_other_*`,
  over a pty pair as `realtime_slcan_pty_*` (python-can's slcan on pyserial's own serial
  port: the code path of a USB-serial SLCAN adapter on the rig), over python-can's
  socketcand client (bulk reads, much less CPU per frame) as `realtime_socketcand_*` and
  over the serial COBS link as `realtime_serial_*`; and beside `realtime_*`, the same 10 s run
  with the live view on (hil.live: its server process fed through the shared-memory ring) and a
  viewer process of the bench's own reading GET /stream all along as `realtime_live_*`
  (`realtime_live_p99_jitter_us`, `realtime_live_overrun_pct` under the same targets;
  `realtime_live_stream_events`: the samples the viewer read, 501 for the whole run);
* `realtime_xcp_*` beside `realtime_xcp_off_*` (targets <= 200 us, <= 0.1 %): XCP_PAIRS pairs
  of 5 s real-time runs, alternating, one without XCP and one with the slave (hil.xcp) and a
  pyxcp master process recording an 8-signal list on the 1 ms event; the medians, best and
  worst of p99 jitter and overruns of each, and the samples the slave queued, dropped and the
  master decoded;
* `pil_lockstep_realtime_factor` (with `_best` and `_worst`): the same lockstep session with
  `--firmware arm`, the tick on the Cortex-M4F image in QEMU over its UART (hil.controller.pil),
  PIL_RUNS runs of PIL_LOCKSTEP_TICKS alternating with the model and the C build in the same
  run (`lockstep_realtime_factor_py_beside_pil`, `lockstep_realtime_factor_c_beside_pil`): how
  fast the emulated MCU runs the loop, beside the host builds; left out (with the reason in
  `pil_skipped`) where the image or QEMU is missing;
* `can_bus_load_pct`: the DBC's frame set at 1 Mbit/s, worst-case stuffing (hil.wire.busload).

A real-time run during which the hypervisor stole more than STEAL_RERUN_PCT of the CPU
time is run again (up to REALTIME_MAX_RUNS, `<prefix>_runs` says how many) and the run with
the least steal is reported: the choice is made on the steal alone, not on the jitter.

`host_load_avg_1min` and `host_steal_pct` are recorded with the real-time figures (and the
steal with the lockstep factor): the load says how busy this machine was; the steal is the
share of its CPU time the hypervisor gave to other guests during the run (/proc/stat). With
SCHED_FIFO no process inside the machine can delay the loop, so what tails remain at a steal
of more than a few percent are the host's: on this VM the same code measured p99 jitter
0.5-1.6 us and 0-0.01 % overruns at ~0 % steal, and 0.8-1.3 ms / 1.4-4.3 % at 10-19 % steal.
"""

from __future__ import annotations

import contextlib
import os
import select
import subprocess
import sys
import tempfile
from typing import Callable

import firmware_c
from hil.controller.realtime import RealtimeRun, run_realtime
from hil.controller.spawn import PlantProcess
from hil.host.pollwait import WAIT_MODES
from hil.host.rtsched import host_cpu_ticks, steal_pct
from hil.live.address import parse_live_address
from hil.live.server import LiveServer
from hil.throughput import measure_lockstep
from hil.transport import TransportConfig
from hil.wire.busload import bus_load

LOCKSTEP_TICKS = 5000
PIL_LOCKSTEP_TICKS = 1000
PIL_RUNS = 3
LOCKSTEP_RUNS = 5
WAIT_RUNS = 3  # per way of waiting, idle and loaded
# a real-time run is repeated while the hypervisor took more than this share of the CPU time
STEAL_RERUN_PCT = 1.0
REALTIME_MAX_RUNS = 3
REALTIME_TICKS = 5000
REALTIME_SLCAN_TICKS = 10000  # the headline figures: 10 s, so 0.1 % is 10 overruns, not 5
RT_PRIORITY = 50


def _cpus() -> tuple[int | None, int | None]:
    """(plant CPU, controller CPU): one each when the process may use two, else no pinning."""
    cpus = sorted(os.sched_getaffinity(0))
    return (cpus[0], cpus[-1]) if len(cpus) >= 2 else (None, None)


class LiveViewer:
    """For a `with` block: the live-view server (hil.live.server, its own process) and a client
    process of the bench's own reading its stream (tools.perf.live_client), connected before
    the block starts; both stopped by their pids at the end. `events`: what the client read."""

    def __enter__(self) -> "LiveViewer":
        self.server = LiveServer(parse_live_address("127.0.0.1:0"))
        try:
            self.client = subprocess.Popen([sys.executable, "-m", "tools.perf.live_client", str(self.server.port)],
                                           stdout=subprocess.PIPE, text=True)
            ready, _, _ = select.select([self.client.stdout], [], [], 30.0)
            line = self.client.stdout.readline().strip() if ready else ""
            if line != "CONNECTED":
                raise RuntimeError(f"live-view bench client: {line or 'no answer within 30 s'}")
        except BaseException:
            self.__exit__()
            raise
        self.events = -1
        return self

    def __exit__(self, *exc) -> None:
        self.server.close()  # ends the stream: the client reports and exits
        client = getattr(self, "client", None)
        if client is not None:
            try:
                out, _ = client.communicate(timeout=30.0)
            except subprocess.TimeoutExpired:
                client.kill()
                out, _ = client.communicate(timeout=10.0)
            last = out.strip().splitlines()[-1:] or [""]
            self.events = int(last[0].split()[1]) if last[0].startswith("EVENTS ") else -1


class XcpMaster:
    """For a `with` block: the XCP slave's endpoint (hil.xcp, on 127.0.0.1) and a pyxcp master
    process of the bench's own (tools.perf.xcp_client) recording an 8-signal 1 ms DAQ list;
    `samples` afterwards: what the master decoded."""

    def __enter__(self) -> "XcpMaster":
        from hil.xcp import XcpEndpoint

        self.endpoint = XcpEndpoint.serve("127.0.0.1", 0)
        self.client = subprocess.Popen([sys.executable, "-m", "tools.perf.xcp_client", str(self.endpoint.server.port)],
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.samples = -1
        return self

    def __exit__(self, *exc) -> None:
        try:
            queued = self.endpoint.slave.xcp_stats.samples
            out, _ = self.client.communicate(f"STOP {queued}\n", timeout=60.0)
            last = out.strip().splitlines()[-1:] or [""]
            self.samples = int(last[0].split()[1]) if last[0].startswith("SAMPLES ") else -1
        except subprocess.TimeoutExpired:
            self.client.kill()
            self.client.communicate(timeout=10.0)
        finally:
            self.endpoint.close()


def _realtime(kind: str, ticks: int, out_dir: str, rt: bool, pty: bool = False, live: bool = False,
              xcp: bool = False) -> dict:
    """One real-time run; `rt`: both processes at SCHED_FIFO RT_PRIORITY, each on its own CPU
    (what a HIL host does; hil.host.rtsched), else the default time-sharing policy; `live`: with
    the live view on and a viewer reading its stream (LiveViewer). The timing dict gets
    "sched_fifo" 1.0 / 0.0: what the controller loop actually ran under."""
    plant_cpu, ctrl_cpu = _cpus() if rt else (None, None)
    extra = ["--rt-priority", str(RT_PRIORITY)] if rt else []
    if plant_cpu is not None:
        extra += ["--cpu", str(plant_cpu)]
    where = ["--pty"] if pty else ["--port", "0"]
    proc = PlantProcess(["--transport", kind, *where, "--mode", "realtime", "--seed", "1",
                         "--duration", f"{ticks * 1e-3 + 30:g}", *extra])
    viewer = LiveViewer() if live else contextlib.nullcontext()
    master = XcpMaster() if xcp else contextlib.nullcontext()
    try:
        cfg = TransportConfig(kind=kind, channel=proc.channel_for(kind))
        with viewer, master:
            outcome = run_realtime(RealtimeRun(out_dir=out_dir, ticks=ticks, transport=cfg, seed=1,
                                               rt_priority=RT_PRIORITY if rt else None, cpu=ctrl_cpu),
                                   live=viewer.server.session("bench") if live else None,
                                   xcp=master.endpoint if xcp else None, xcp_wait_s=60.0 if xcp else 0.0)
    finally:
        proc.stop(10.0)
    timing = dict(outcome.record["timing"])
    if xcp:
        timing["xcp_samples"] = float(outcome.record["xcp"]["samples"])
        timing["xcp_overruns"] = float(outcome.record["xcp"]["overruns"])
        timing["xcp_master_samples"] = float(master.samples)
    if live:
        timing["live_stream_events"] = float(viewer.events)
    timing["plant_step_lateness_us"] = (proc.summary or {}).get("step_lateness_us", {"p99": -1.0, "max": -1.0})
    sched = outcome.record.get("scheduling") or {}
    timing["sched_fifo"] = 1.0 if sched.get("policy") == "SCHED_FIFO" else 0.0
    return timing


class CompetingLoad:
    """One CPU-bound process of the bench's own for the length of a `with` block, stopped by
    its pid at the end (nothing else is touched)."""

    def __enter__(self) -> "CompetingLoad":
        self.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        return self

    def __exit__(self, *exc) -> None:
        self.proc.kill()
        self.proc.wait(10.0)


def _lockstep_runs(progress: Callable[[str], None], runs_n: int, wait: str = "adaptive",
                   label: str = "") -> list[tuple[dict, float]]:
    runs = []
    for i in range(runs_n):
        progress(f"lockstep over the SLCAN socket{label}, wait {wait}, {LOCKSTEP_TICKS} ticks "
                 f"(run {i + 1} of {runs_n})")
        host0 = host_cpu_ticks()
        lock = measure_lockstep("slcan", ticks=LOCKSTEP_TICKS, seed=1, wait=wait)
        runs.append((lock, steal_pct(host0, host_cpu_ticks())))
    return runs


def _median(values: list[float]) -> float:
    return sorted(values)[len(values) // 2]


def _lockstep_best(progress: Callable[[str], None]) -> tuple[dict, list[float], list[float]]:
    """LOCKSTEP_RUNS lockstep runs; the fastest one's figures (the run least disturbed by the
    rest of the machine, as timeit keeps its best), with every run's factor and host steal."""
    runs = _lockstep_runs(progress, LOCKSTEP_RUNS)
    best = max(runs, key=lambda r: r[0]["lockstep_realtime_factor"])[0]
    return best, [r[0]["lockstep_realtime_factor"] for r in runs], [r[1] for r in runs]


def _realtime_least_steal(kind: str, ticks: int, out_dir: str, rt: bool, pty: bool,
                          progress: Callable[[str], None], live: bool = False,
                          xcp: bool = False) -> tuple[dict, int]:
    """One real-time run, repeated (up to REALTIME_MAX_RUNS) while the hypervisor stole more
    than STEAL_RERUN_PCT of the machine's CPU time during it; the run with the least steal is
    kept. The choice looks only at the steal, never at the jitter. Returns (timing, runs)."""
    kept = None
    for i in range(REALTIME_MAX_RUNS):
        t = _realtime(kind, ticks, os.path.join(out_dir, str(i)), rt, pty, live, xcp=xcp)
        if kept is None or 0 <= t["host_steal_pct"] < kept["host_steal_pct"]:
            kept = t
        if t["host_steal_pct"] <= STEAL_RERUN_PCT:  # also -1: no steal figure on this host
            return kept, i + 1
        progress(f"  host steal {t['host_steal_pct']:.1f} % during that run: again")
    return kept, REALTIME_MAX_RUNS


# (transport, key prefix, ticks, SCHED_FIFO, over a pty, with the live view and a viewer)
REALTIME_CASES = (("slcan", "realtime", REALTIME_SLCAN_TICKS, True, False, False),
                  ("slcan", "realtime_live", REALTIME_SLCAN_TICKS, True, False, True),
                  ("slcan", "realtime_sched_other", REALTIME_TICKS, False, False, False),
                  ("slcan", "realtime_slcan_pty", REALTIME_TICKS, True, True, False),
                  ("socketcand", "realtime_socketcand", REALTIME_TICKS, True, False, False),
                  ("serial", "realtime_serial", REALTIME_TICKS, True, False, False))


XCP_PAIRS = 3
XCP_TICKS = 5000


def _xcp_figures(progress: Callable[[str], None], out: dict[str, float]) -> None:
    """XCP_PAIRS pairs of real-time runs over the SLCAN socket at SCHED_FIFO, each pair one run
    without XCP and one with the slave and a pyxcp master recording an 8-signal 1 ms DAQ list,
    alternating: the medians, best and worst of p99 jitter and overruns of both, side by side.
    Each run is repeated while the hypervisor stole more than STEAL_RERUN_PCT during it, as the
    other real-time figures are (`_realtime_least_steal`; `<prefix>_runs` counts every run)."""
    runs: dict[str, list[dict]] = {"realtime_xcp_off": [], "realtime_xcp": []}
    counts = {"realtime_xcp_off": 0, "realtime_xcp": 0}
    with tempfile.TemporaryDirectory(prefix="bench_xcp_") as tmp:
        for i in range(XCP_PAIRS):
            for prefix, on in (("realtime_xcp_off", False), ("realtime_xcp", True)):
                progress(f"real time over slcan, {XCP_TICKS} ticks, SCHED_FIFO, "
                         f"{'with' if on else 'without'} a 1 ms XCP DAQ list (pair {i + 1} of {XCP_PAIRS})")
                t, n = _realtime_least_steal("slcan", XCP_TICKS, os.path.join(tmp, f"{prefix}{i}"), True, False,
                                             progress, xcp=on)
                runs[prefix].append(t)
                counts[prefix] += n
    for prefix, ts in runs.items():
        out[f"{prefix}_runs"] = counts[prefix]
        p99 = sorted(t["period_jitter_us"]["p99"] for t in ts)
        over = sorted(t["overrun_pct"] for t in ts)
        out[f"{prefix}_p99_jitter_us_median"] = _median(p99)
        out[f"{prefix}_p99_jitter_us_best"] = p99[0]
        out[f"{prefix}_p99_jitter_us_worst"] = p99[-1]
        out[f"{prefix}_overrun_pct_median"] = _median(over)
        out[f"{prefix}_overrun_pct_best"] = over[0]
        out[f"{prefix}_overrun_pct_worst"] = over[-1]
        out[f"{prefix}_host_steal_pct_max"] = max(t["host_steal_pct"] for t in ts)
        out[f"{prefix}_controller_cpu_us_per_tick_median"] = _median([t["controller_cpu_us_per_tick"] for t in ts])
    xs = runs["realtime_xcp"]
    out["realtime_xcp_samples_min"] = min(t["xcp_samples"] for t in xs)
    out["realtime_xcp_overruns_max"] = max(t["xcp_overruns"] for t in xs)
    out["realtime_xcp_master_samples_min"] = min(t["xcp_master_samples"] for t in xs)
    progress(f"1 ms XCP DAQ list: p99 jitter median {out['realtime_xcp_p99_jitter_us_median']:.0f} us "
             f"(without: {out['realtime_xcp_off_p99_jitter_us_median']:.0f} us), overruns median "
             f"{out['realtime_xcp_overrun_pct_median']:.2f} % "
             f"(without: {out['realtime_xcp_off_overrun_pct_median']:.2f} %), "
             f"samples dropped at most {out['realtime_xcp_overruns_max']:.0f}")


def run(progress: Callable[[str], None], parts: list[str] | None = None) -> dict[str, float]:
    """Every figure; with `parts` (`python -m tools.perf --only tools.perf.sessions:realtime,realtime_live`)
    only the real-time runs of those key prefixes (`realtime_xcp`: the XCP pairs)."""
    known = [c[1] for c in REALTIME_CASES] + ["realtime_xcp"]
    if parts is not None and not set(parts) <= set(known):
        raise ValueError(f"tools.perf.sessions parts {sorted(set(parts) - set(known))}: expected some of {known}")
    out: dict[str, float] = {}
    if parts is None:
        _lockstep_figures(progress, out)
    _realtime_figures(progress, out, parts)
    if parts is None or "realtime_xcp" in parts:
        _xcp_figures(progress, out)
    if parts is None:
        out["can_bus_load_pct"] = bus_load().load_pct
        progress(f"lockstep x{out['lockstep_realtime_factor']:.2f} "
                 f"(host steal {out['lockstep_host_steal_pct']:.1f} %), "
                 f"real time p99 jitter {out['realtime_p99_jitter_us']:.0f} us, "
                 f"overruns {out['realtime_overrun_pct']:.2f} % "
                 f"(host steal {out['realtime_host_steal_pct']:.1f} %), bus load {out['can_bus_load_pct']:.1f} %")
    if "realtime_live_p99_jitter_us" in out:
        progress(f"with the live view and a viewer: p99 jitter {out['realtime_live_p99_jitter_us']:.0f} us, overruns "
                 f"{out['realtime_live_overrun_pct']:.2f} %, {out['realtime_live_stream_events']:.0f} samples streamed")
    return out


def _lockstep_figures(progress: Callable[[str], None], out: dict[str, float]) -> None:
    lock, factors, steals = _lockstep_best(progress)
    out["lockstep_realtime_factor"] = lock["lockstep_realtime_factor"]
    out["lockstep_realtime_factor_median"] = sorted(factors)[len(factors) // 2]
    out["lockstep_realtime_factor_worst"] = min(factors)
    out["lockstep_host_steal_pct"] = max(steals)
    with CompetingLoad():
        runs = _lockstep_runs(progress, LOCKSTEP_RUNS, label=" under load")
    loaded = [r[0]["lockstep_realtime_factor"] for r in runs]
    out["lockstep_loaded_realtime_factor_median"] = _median(loaded)
    if firmware_c.library_path().exists():   # the C build through its binding, alternating with the model
        c_runs, py_runs = [], []
        for _ in range(3):
            for runs, build in ((c_runs, "c"), (py_runs, "py")):
                runs.append(measure_lockstep("slcan", ticks=LOCKSTEP_TICKS, seed=1, firmware=build)
                            ["lockstep_realtime_factor"])
        out["lockstep_realtime_factor_c"] = _median(c_runs)
        out["lockstep_realtime_factor_py_beside_c"] = _median(py_runs)
    out["lockstep_loaded_realtime_factor_best"] = max(loaded)
    out["lockstep_loaded_realtime_factor_worst"] = min(loaded)
    _pil_figures(progress, out)
    for mode in WAIT_MODES:
        idle = [r[0]["lockstep_realtime_factor"] for r in _lockstep_runs(progress, WAIT_RUNS, mode)]
        with CompetingLoad():
            busy = [r[0]["lockstep_realtime_factor"] for r in _lockstep_runs(progress, WAIT_RUNS, mode, " under load")]
        out[f"lockstep_wait_{mode}_idle_median"] = _median(idle)
        out[f"lockstep_wait_{mode}_loaded_median"] = _median(busy)
    for key in ("lockstep_us_per_tick", "lockstep_firmware_us_per_tick", "lockstep_controller_cpu_us_per_tick",
                "lockstep_plant_cpu_us_per_tick", "lockstep_cpu_bound_realtime_factor"):
        if key in lock:
            out[key] = lock[key]


def _pil_figures(progress: Callable[[str], None], out: dict) -> None:
    """The lockstep session with the tick on the emulated MCU, alternating with py and c."""
    from hil.controller import pil

    why = pil.missing_reason()
    if why is not None:
        out["pil_skipped"] = why
        progress(f"pil: skipped ({why})")
        return
    builds = ["arm", "py"] + (["c"] if firmware_c.library_path().exists() else [])
    runs: dict[str, list[float]] = {b: [] for b in builds}
    for _ in range(PIL_RUNS):
        for build in builds:
            runs[build].append(measure_lockstep("slcan", ticks=PIL_LOCKSTEP_TICKS, seed=1, firmware=build)
                               ["lockstep_realtime_factor"])
    pil.close_targets()
    out["pil_lockstep_realtime_factor"] = _median(runs["arm"])
    out["pil_lockstep_realtime_factor_best"] = max(runs["arm"])
    out["pil_lockstep_realtime_factor_worst"] = min(runs["arm"])
    out["lockstep_realtime_factor_py_beside_pil"] = _median(runs["py"])
    if "c" in runs:
        out["lockstep_realtime_factor_c_beside_pil"] = _median(runs["c"])
    progress(f"pil lockstep x{out['pil_lockstep_realtime_factor']:.3f} (py x{_median(runs['py']):.2f} beside it)")


def _realtime_figures(progress: Callable[[str], None], out: dict[str, float], parts: list[str] | None) -> None:
    with tempfile.TemporaryDirectory(prefix="bench_hil_") as tmp:
        for kind, prefix, ticks, rt, pty, live in REALTIME_CASES:
            if parts is not None and prefix not in parts:
                continue
            progress(f"real time over {kind}{' (pty)' if pty else ''}, {ticks} ticks, "
                     f"{'SCHED_FIFO' if rt else 'SCHED_OTHER'}{', live view and a viewer' if live else ''}")
            t, n_runs = _realtime_least_steal(kind, ticks, os.path.join(tmp, prefix), rt, pty, progress, live)
            out[f"{prefix}_runs"] = float(n_runs)
            out[f"{prefix}_sched_fifo"] = t["sched_fifo"]
            out[f"{prefix}_p50_jitter_us"] = t["period_jitter_us"]["p50"]
            out[f"{prefix}_p99_jitter_us"] = t["period_jitter_us"]["p99"]
            out[f"{prefix}_max_jitter_us"] = t["period_jitter_us"]["max"]
            out[f"{prefix}_overrun_pct"] = t["overrun_pct"]
            out[f"{prefix}_controller_cpu_us_per_tick"] = t["controller_cpu_us_per_tick"]
            out[f"{prefix}_host_load_avg_1min"] = t["host_load_avg_1min"]
            out[f"{prefix}_host_steal_pct"] = t["host_steal_pct"]
            # the plant process's own 1 kHz clock: how late its steps started
            out[f"{prefix}_plant_p99_step_lateness_us"] = t["plant_step_lateness_us"]["p99"]
            out[f"{prefix}_plant_max_step_lateness_us"] = t["plant_step_lateness_us"]["max"]
            if live:
                out[f"{prefix}_stream_events"] = t["live_stream_events"]
