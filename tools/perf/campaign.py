"""Benchmarks of scenario campaigns (`eha campaign`) for `make bench`:

* campaign_inprocess_scenarios_per_minute: in-process scenarios (2 s of road each, LQG, both
  builds, half of them with a fault) run one after the other in this process;
* campaign_inprocess_scenarios_per_minute_2_workers: the same scenarios on a LocalCluster of
  2 worker processes on 127.0.0.1 (started, and warmed up with one scenario per worker, before
  the clock starts);
* campaign_speedup_2_workers: the ratio of the two, measured side by side (target >= 1.7 on an
  idle 2-core machine);
* campaign_bench_load_average_1min: the host's 1-minute load average at the end, beside the
  figures (on a shared machine the speedup says as much about the neighbours as about us);
* campaign_wire_scenarios_per_minute: wire scenarios (1 s of road each, a plant process and a
  lockstep session over SLCAN on 127.0.0.1 each) in this process.

The gain-table design and the C library build happen before the clock starts: what is timed is
the scenarios themselves (tools.campaign.scenario.run_job through the executor)."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Callable

from tools.campaign.firmware import prepare, ref_for
from tools.campaign.scenario import run_job
from tools.campaign.spec import load_campaign
from tools.executor import DaskExecutor, Executor, InProcessExecutor

CAMPAIGN = """schema = "eha-campaign"
version = 1
name = "bench"
[faults.adc_stale]
start_s = 0.5
window_s = 0.02
[[matrix]]
mode = "{mode}"
road = ["C", "D"]
speed_m_s = {speeds}
duration_s = {duration}
seed_range = [1, {seeds}]
supercap_initial_v = 8.95
firmware = {builds}
faults = ["none", "adc_stale"]
"""


def _jobs(tmp: Path, name: str, **fill) -> list[dict]:
    f = tmp / f"{name}.toml"
    f.write_text(CAMPAIGN.format(**fill))
    campaign = load_campaign(f)
    out = tmp / name
    refs = prepare(campaign, out, progress=lambda _m: None)
    return [{"scenario": sc, "firmware": ref_for(refs, sc), "run": campaign.run, "bounds": campaign.bounds,
             "out": str(out)} for sc in campaign.scenarios]


def _per_minute(ex: Executor, jobs: list[dict]) -> float:
    t0 = time.perf_counter()
    for _i, row, error in ex.imap_calls(run_job, jobs):
        if error is not None or row["error"]:
            raise RuntimeError(f"bench scenario failed: {error or row['error']}")
    return 60.0 * len(jobs) / (time.perf_counter() - t0)


def run(progress: Callable[[str], None]) -> dict[str, float]:
    figures: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="eha-bench-campaign-") as d:
        tmp = Path(d)
        import firmware_c

        builds = '["py", "c"]' if firmware_c.library_path().exists() else '["py"]'
        jobs = _jobs(tmp, "inprocess", mode="inprocess", speeds="[10.0, 25.0]", duration=2.0, seeds=3,
                     builds=builds)
        warm = _jobs(tmp, "warm", mode="inprocess", speeds="[10.0]", duration=1.0, seeds=1, builds=builds)
        InProcessExecutor().imap_calls(run_job, warm[:1]).__next__()   # this process's imports
        figures["campaign_inprocess_scenarios_per_minute"] = _per_minute(InProcessExecutor(), jobs)
        progress(f"{len(jobs)} in-process scenarios in this process: "
                 f"{figures['campaign_inprocess_scenarios_per_minute']:.0f} per minute")
        with DaskExecutor(workers=2) as ex:
            list(ex.imap_calls(run_job, warm[:2]))   # each worker's imports, not a scenario's cost
            figures["campaign_inprocess_scenarios_per_minute_2_workers"] = _per_minute(ex, jobs)
        progress(f"on 2 workers: {figures['campaign_inprocess_scenarios_per_minute_2_workers']:.0f} per minute")
        figures["campaign_speedup_2_workers"] = (figures["campaign_inprocess_scenarios_per_minute_2_workers"]
                                                 / figures["campaign_inprocess_scenarios_per_minute"])
        wire = _jobs(tmp, "wire", mode="wire", speeds="[20.0]", duration=1.0, seeds=1, builds='["py"]')
        figures["campaign_wire_scenarios_per_minute"] = _per_minute(InProcessExecutor(), wire)
        progress(f"{len(wire)} wire scenarios in this process: "
                 f"{figures['campaign_wire_scenarios_per_minute']:.1f} per minute")
    figures["campaign_bench_load_average_1min"] = os.getloadavg()[0]
    return figures
