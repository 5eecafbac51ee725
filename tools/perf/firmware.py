"""`make bench` figures of the firmware: the time of one tick in CPython on this machine.

The input stream is realistic: the ADC/speed inputs of a closed-loop run of the firmware
over the scalar plant on a class C road at 20 m/s (tools.firmware.fwsim), replayed through fresh
controllers (a replay from reset repeats the closed-loop run tick for tick). Each tick is
timed alone with time.perf_counter_ns; the figures are the median and the 99th percentile
over all timed ticks (target: median <= 30 us, p99 <= 100 us; shown, not asserted)."""

from __future__ import annotations

import os
import shlex
import shutil
import time
from array import array
from typing import Callable

from firmware_py import constants as C
from firmware_py.controller import POLICY_LQG, POLICY_PAPER_RULE, Controller
from plant_sim.params import load_params
from plant_sim.road import iso8608_road
from tools.firmware.fwsim import run_closed_loop

STREAM_TICKS = 5000
REPEATS = 5          # 25 000 timed ticks per policy


def _percentile(sorted_ns: list[int], q: float) -> float:
    k = min(len(sorted_ns) - 1, max(0, int(round(q * (len(sorted_ns) - 1)))))
    return sorted_ns[k] / 1000.0


def time_ticks(policy: int, stream: list[tuple[int, array, int, int]], repeats: int,
               build: type = Controller) -> list[int]:
    clock = time.perf_counter_ns
    out: list[int] = []
    for _ in range(repeats):
        ctl = build(policy=policy)
        step = ctl.step
        for adc_status, counts, speed_status, speed in stream:
            t0 = clock()
            step(adc_status, counts, speed_status, speed)
            out.append(clock() - t0)
    return out


def _c_build(stream: list[tuple[int, array, int, int]], progress: Callable[[str], None]) -> dict[str, float]:
    """The C build's tick: one call from Python through the binding (what the HIL pays per
    tick) on the same stream, side by side with the model above, and the tick in a native loop
    (tools.firmware.c_check's timing program, built with the Makefile's strict flags). Missing when the
    C build is not there (gcc absent)."""
    import firmware_c

    if not firmware_c.library_path().exists():
        progress("C build not there (make c-lib): C tick figures skipped")
        return {}
    out: dict[str, float] = {}
    ns = sorted(time_ticks(POLICY_LQG, stream, REPEATS, build=firmware_c.Controller))
    out["tick_c_binding_us_median"] = _percentile(ns, 0.5)
    out["tick_c_binding_us_p99"] = _percentile(ns, 0.99)
    cc, cflags = os.environ.get("EHA_FW_CC", "gcc"), os.environ.get("EHA_FW_CFLAGS")
    if cflags and shutil.which(cc):
        from tools.firmware import c_check

        report: dict = {}
        c_check.tick_cost(cc, shlex.split(cflags) + [f"-I{c_check.FW}"], report)
        out["tick_c_us_median"] = report["tick_c_us_median"]
        out["tick_c_us_p99"] = report["tick_c_us_p99"]
    progress(f"C build: binding median {out['tick_c_binding_us_median']:.2f} us"
             + (f", native median {out['tick_c_us_median']:.3f} us" if "tick_c_us_median" in out else ""))
    return out


def run(progress: Callable[[str], None]) -> dict[str, float]:
    params = load_params(C.PARAM_SET_SOURCE)
    road = iso8608_road("C", 20.0, STREAM_TICKS * 1e-3 + 0.01, 1e-3, seed=21)
    progress(f"closed-loop run for the input stream ({STREAM_TICKS} ticks, C road 20 m/s)")
    t0 = time.perf_counter()
    rec = run_closed_loop(params, road, ticks=STREAM_TICKS, policy=POLICY_LQG, seed=5, supercap_initial_v=6.0)
    closed_loop_s = time.perf_counter() - t0
    stream = [(rec.adc_status[k], array("H", rec.counts[k]), rec.speed_status[k], rec.speed[k])
              for k in range(STREAM_TICKS)]
    figures: dict[str, float] = {}
    for name, policy in (("", POLICY_LQG), ("paper_rule_", POLICY_PAPER_RULE)):
        ns = sorted(time_ticks(policy, stream, REPEATS))
        figures[f"tick_{name}median_us"] = _percentile(ns, 0.5)
        figures[f"tick_{name}p99_us"] = _percentile(ns, 0.99)
        progress(f"policy {policy}: {len(ns)} ticks, median {figures[f'tick_{name}median_us']:.1f} us, "
                 f"p99 {figures[f'tick_{name}p99_us']:.1f} us")
    figures["tick_mean_us"] = sum(time_ticks(POLICY_LQG, stream, 1)) / STREAM_TICKS / 1000.0
    figures.update(_c_build(stream, progress))
    figures["firmware_closed_loop_realtime_factor"] = (STREAM_TICKS * 1e-3) / closed_loop_s
    figures["firmware_faults_in_stream"] = float(sum(1 for f in rec.fault if f))
    return figures
