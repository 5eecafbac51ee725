"""`make bench` figures of the HIL wire (tools.bench imports this module).

* `lockstep_realtime_factor`: simulated seconds per wall second of a lockstep session over
  the SLCAN socket against the plant in its own process (hil.throughput.measure_lockstep;
  target >= 5), with the per-tick split it measures beside it;
* `realtime_p99_jitter_us`, `realtime_overrun_pct` (targets <= 200 us, <= 0.1 %): a 10 s
  RealtimeSession against `python -m hil.plant_server --mode realtime` over the SLCAN socket
  (the rig's code path), with p50 / max and the controller's CPU per tick beside them, both
  processes at SCHED_FIFO priority RT_PRIORITY on a CPU each (how a HIL host runs them;
  `realtime_sched_fifo` is 1 when the kernel granted it, 0 when it refused and the run was
  time-shared); beside it the same under the default policy as `realtime_sched_other_*`,
  and over python-can's socketcand client (bulk reads, much less CPU per frame) as
  `realtime_socketcand_*` and over the serial COBS link as `realtime_serial_*`;
* `can_bus_load_pct`: the DBC's frame set at 1 Mbit/s, worst-case stuffing (hil.busload).

`host_load_avg_1min` is recorded with the real-time figures: on a shared machine the
loop's jitter is mostly other processes' scheduling, and the number says how loaded it was.
"""

from __future__ import annotations

import os
import tempfile
from typing import Callable

from hil.busload import bus_load
from hil.realtime import RealtimeRun, run_realtime
from hil.spawn import PlantProcess
from hil.throughput import measure_lockstep
from hil.transport import TransportConfig

LOCKSTEP_TICKS = 5000
REALTIME_TICKS = 5000
REALTIME_SLCAN_TICKS = 10000  # the headline figures: 10 s, so 0.1 % is 10 overruns, not 5
RT_PRIORITY = 50


def _cpus() -> tuple[int | None, int | None]:
    """(plant CPU, controller CPU): one each when the process may use two, else no pinning."""
    cpus = sorted(os.sched_getaffinity(0))
    return (cpus[0], cpus[-1]) if len(cpus) >= 2 else (None, None)


def _realtime(kind: str, ticks: int, out_dir: str, rt: bool) -> dict:
    """One real-time run; `rt`: both processes at SCHED_FIFO RT_PRIORITY, each on its own CPU
    (what a HIL host does; hil.rtsched), else the default time-sharing policy. The timing dict
    gets "sched_fifo" 1.0 / 0.0: what the controller loop actually ran under."""
    plant_cpu, ctrl_cpu = _cpus() if rt else (None, None)
    extra = ["--rt-priority", str(RT_PRIORITY)] if rt else []
    if plant_cpu is not None:
        extra += ["--cpu", str(plant_cpu)]
    proc = PlantProcess(["--transport", kind, "--port", "0", "--mode", "realtime", "--seed", "1",
                         "--duration", f"{ticks * 1e-3 + 30:g}", *extra])
    try:
        cfg = TransportConfig(kind=kind, channel=proc.channel_for(kind))
        outcome = run_realtime(RealtimeRun(out_dir=out_dir, ticks=ticks, transport=cfg, seed=1,
                                           rt_priority=RT_PRIORITY if rt else None, cpu=ctrl_cpu))
    finally:
        proc.stop(10.0)
    timing = dict(outcome.record["timing"])
    sched = outcome.record.get("scheduling") or {}
    timing["sched_fifo"] = 1.0 if sched.get("policy") == "SCHED_FIFO" else 0.0
    return timing


def run(progress: Callable[[str], None]) -> dict[str, float]:
    out: dict[str, float] = {}
    progress(f"lockstep over the SLCAN socket, {LOCKSTEP_TICKS} ticks")
    lock = measure_lockstep("slcan", ticks=LOCKSTEP_TICKS, seed=1)
    out["lockstep_realtime_factor"] = lock["lockstep_realtime_factor"]
    for key in ("lockstep_us_per_tick", "lockstep_firmware_us_per_tick", "lockstep_controller_cpu_us_per_tick",
                "lockstep_plant_cpu_us_per_tick", "lockstep_cpu_bound_realtime_factor"):
        if key in lock:
            out[key] = lock[key]
    with tempfile.TemporaryDirectory(prefix="bench_hil_") as tmp:
        for kind, prefix, ticks, rt in (("slcan", "realtime", REALTIME_SLCAN_TICKS, True),
                                        ("slcan", "realtime_sched_other", REALTIME_TICKS, False),
                                        ("socketcand", "realtime_socketcand", REALTIME_TICKS, True),
                                        ("serial", "realtime_serial", REALTIME_TICKS, True)):
            progress(f"real time over {kind}, {ticks} ticks, {'SCHED_FIFO' if rt else 'SCHED_OTHER'}")
            t = _realtime(kind, ticks, os.path.join(tmp, prefix), rt)
            out[f"{prefix}_sched_fifo"] = t["sched_fifo"]
            out[f"{prefix}_p50_jitter_us"] = t["period_jitter_us"]["p50"]
            out[f"{prefix}_p99_jitter_us"] = t["period_jitter_us"]["p99"]
            out[f"{prefix}_max_jitter_us"] = t["period_jitter_us"]["max"]
            out[f"{prefix}_overrun_pct"] = t["overrun_pct"]
            out[f"{prefix}_controller_cpu_us_per_tick"] = t["controller_cpu_us_per_tick"]
            out[f"{prefix}_host_load_avg_1min"] = t["host_load_avg_1min"]
    out["can_bus_load_pct"] = bus_load().load_pct
    progress(f"lockstep x{out['lockstep_realtime_factor']:.2f}, real time p99 jitter "
             f"{out['realtime_p99_jitter_us']:.0f} us, overruns {out['realtime_overrun_pct']:.2f} %, "
             f"bus load {out['can_bus_load_pct']:.1f} %")
    return out
