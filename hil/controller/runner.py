"""One closed-loop lockstep run, end to end: spawn the plant process, open the transport,
run the firmware for N ticks over the wire, stop, and write the outputs.

    outcome = run_lockstep(LockstepRun(out_dir="out/run", ticks=10_000, seed=1))
    outcome.record      # the session record (also at out_dir/session.json)
    outcome.log_path    # out_dir/frames.blf: every frame both directions (controller side)
    outcome.truth_path  # out_dir/plant_truth.csv: the plant's physical outputs per step

The building block for `make demo`, benches and tests: nothing here is specific to one of them.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from hil.controller.livefeed import LiveFeed
from hil.controller.session import LockstepSession, SessionRun, attach_xcp, firmware_identity, new_controller
from hil.controller.spawn import PlantProcess, plant_args
from hil.host.stopping import StopRequest
from hil.transport import TransportConfig, open_transport
from hil.wire.busload import bus_load
from hil.wire.codec import FrameCodec
from hil.wire.log import FrameLog, write_session_record
from plant_sim.params import load_params


@dataclass(frozen=True, kw_only=True)
class LockstepRun(SessionRun):
    """A lockstep run against a plant process this run spawns (out_dir, ticks, seed, policy,
    log_name: hil.controller.session.SessionRun)."""

    transport: str = "slcan"  # "slcan", "socketcand" or "serial"
    params: str = "paper_table1"
    road: str = "C"
    speed_m_s: float = 20.0
    supercap_initial_v: float | None = None
    truth: bool = True
    # plant-side faults, each NAME@START[-END] in plant steps (hil.wire.protocol.parse_plant_fault)
    plant_faults: tuple[str, ...] = ()
    # an FMU as the plant and its mapping file (the plant process's --plant-fmu, --fmu-map; docs/fmi.md)
    plant_fmu: str | None = None
    fmu_map: str | None = None
    # the vehicle's drive-mode schedule the plant plays, MODE[@STEP][,...] (None: balanced)
    drive_mode: str | None = None


@dataclass(frozen=True)
class LockstepOutcome:
    record: dict
    log_path: Path
    record_path: Path
    truth_path: Path | None
    plant_log_lines: list[str]


def read_truth(path: Path) -> dict[str, list[float]]:
    """A plant_truth.csv (the plant process's `--truth`: its physical outputs per step) by
    column; {} for a file with no rows."""
    with Path(path).open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    # an empty cell is a column the plant does not fill (an FMU plant's, docs/fmi.md): NaN
    return {k: [float(r[k]) if r[k] != "" else math.nan for r in rows] for k in (rows[0] if rows else {})}


def run_lockstep(run: LockstepRun, progress: Callable[[int], None] | None = None,
                 stop: StopRequest | None = None, live=None, xcp=None, xcp_wait_s: float = 0.0) -> LockstepOutcome:
    """Spawn the plant process, run the lockstep session with its frame log, stop the plant and
    write the session record, at the start ("running") and at the end ("complete", "stopped"
    when `stop` ended it early, "failed" on an error), as hil.controller.realtime.run_realtime.
    `live`: a hil.live.server.LiveChannel the session's display samples go to (docs/live.md).
    `xcp`: a hil.xcp.XcpEndpoint that measures this session's firmware (docs/xcp.md); lossless in
    lockstep (a full DAQ queue makes the session wait); `xcp_wait_s`: how long the session waits
    before its start for the master to start DAQ (0: it does not wait)."""
    controller = new_controller(run.firmware, run.policy, run.passive_code)  # a missing C build: before anything opens
    out = Path(run.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = load_params(run.params)
    truth_path = out / "plant_truth.csv" if run.truth else None
    xcp_can = xcp if getattr(xcp, "transport", "tcp") == "can" else None  # XCP on CAN: on this session's bus
    xcp_ids = xcp_can.ids if xcp_can is not None else None
    codec = FrameCodec(xcp_can_ids=xcp_ids)
    proc = PlantProcess(plant_args(run.transport, ticks=run.ticks, seed=run.seed, params=run.params, road=run.road,
                                   speed_m_s=run.speed_m_s, supercap_initial_v=run.supercap_initial_v,
                                   truth=truth_path, faults=run.plant_faults, plant_fmu=run.plant_fmu,
                                   fmu_map=run.fmu_map, drive_mode=run.drive_mode, xcp_can_ids=xcp_ids))
    cfg = TransportConfig(kind=run.transport, channel=proc.channel_for(run.transport))
    link = open_transport(cfg)
    if xcp_can is not None:
        # where a master joins: the plant process's bus, over socketcand at its port
        xcp_can.joined(f"socketcand://{proc.address}" if proc.port is not None else f"{run.transport}:{proc.url}")
    log = FrameLog(out / run.log_name)
    t0 = time.time()
    identity = {
        "configuration": {**asdict(run), "transport_config": cfg.to_dict(), "dbc": codec.dbc_path.name},
        "params_hash": params.hash,  # the plant's set (the firmware's is under "firmware")
        "firmware": firmware_identity(controller),
        "started_unix_s": t0,
        "bus_load_pct": bus_load(codec).load_pct,
        "log": str(log.path),
    }
    record_path = write_session_record(out / "session.json", {**identity, "status": "running"})
    session = LockstepSession(link, controller, codec=codec, log=log)
    feed = LiveFeed(live, session) if live is not None else None
    session.live = feed
    status = "failed"
    try:
        if xcp is not None:
            attach_xcp(session, xcp, lossless=True, wait_s=xcp_wait_s)
        session.start(seed=run.seed)
        session.run(run.ticks, progress=progress, stop=stop)
        session.stop()
        status = "stopped" if session.stop_info else "complete"
    finally:
        if feed is not None:
            feed.finish()
        if xcp_can is not None:
            xcp_can.server.bind(None)  # the bus closes with the session
        link.close()
        log.close()
        proc.stop(10.0)
        if proc.summary and proc.summary.get("plant_fmu_error"):
            status = "failed"   # the plant FMU failed mid-run (docs/fmi.md): what ran is logged
        record = {**identity, "status": status, **session.record(), "plant": proc.summary}
        if xcp is not None:
            record["xcp"] = xcp.record()
        write_session_record(record_path, record)
    return LockstepOutcome(record, log.path, record_path, truth_path, list(proc.lines))
