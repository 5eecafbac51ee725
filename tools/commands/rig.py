"""`eha rig --interface I --channel C --bitrate B [--duration S] [--out DIR]`: the real-time
session against a bench rig through any python-can interface.

The firmware ticks on its own 1 kHz clock (hil.controller.realtime.RealtimeSession) and talks to the rig
over `can.Bus(interface=I, channel=C, bitrate=B)`: `pcan`/`PCAN_USBBUS1`, `socketcan`/`can0`,
`kvaser`/`0`, `slcan`/`/dev/ttyACM0`, ... The rig speaks the frames of hil/eha.dbc (it is
started and stopped by HIL_CTRL in real-time mode, like the plant process), so the same
command drives `python -m hil.plant_server --mode realtime` through
`--interface slcan --channel socket://127.0.0.1:PORT`.

Writes DIR/frames.blf (every frame both directions; `--log-format asc` for ASC) and
DIR/session.json (configuration, firmware constants' hashes, versions, metrics, timing:
jitter and overruns, fault events) and DIR/report.html (tools.outputs.report: the session report with
its traces and jitter histogram, self-contained), which feed `eha log2csv` / `eha identify` /
`eha discrepancy`.

`--xcp HOST:PORT` serves XCP on TCP beside the session (hil.xcp, docs/xcp.md): a master records
the firmware's signals on its 1 ms and 10 ms events (a full DAQ queue drops samples and counts
them: real time never waits for the master) and reads the calibration pages. `--xcp-can
[--xcp-can-ids MASTER,SLAVE]` serves XCP on CAN on the rig's own bus instead (the master joins
it with its own adapter; docs/xcp.md#xcp-on-can): calibration and the 10 ms event, at most
hil.xcp.can.RT_FRAMES_PER_TICK DAQ frames a period.

`--live HOST:PORT` shows the session live (hil.live, docs/live.md): the loop publishes display
samples into a shared-memory ring and never waits for the viewer.

Exit 0 after the run; 2 on bad input (an interface python-can does not have, named in the
message; a python-can interface that is not a local adapter, socketcan, slcan, socketcand or
virtual, which could send onto the machine's network: hil.transport.LOCAL_INTERFACES; a bad
number); 1 when
the interface cannot be opened or the rig does not answer.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from hil.controller.realtime import DEFAULT_SPIN_US, RealtimeRun, run_realtime
from hil.controller.session import FIRMWARE_POLICIES, add_firmware_argument
from hil.host.rtsched import RealtimeSched
from hil.host.stopping import stop_on_signals
from hil.live.address import add_live_arguments
from hil.live.server import run_with_live
from hil.transport import TransportConfig, TransportError
from hil.wire.protocol import DRIVE_MODES
from hil.xcp.cli import add_xcp_arguments, announce_line, xcp_from_args
from tools.cliargs import RigConfigError, check_bitrate, check_interface, dbc_xcp_can_ids
from tools.outputs.mf4 import log_to_mf4
from tools.outputs.report import session_report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--interface", required=True, help="python-can interface (pcan, socketcan, slcan, kvaser, ...)")
    parser.add_argument("--channel", required=True, help="python-can channel (PCAN_USBBUS1, can0, "
                                                         "socket://127.0.0.1:PORT, ...)")
    parser.add_argument("--bitrate", type=int, default=1_000_000, help="CAN bit rate, bit/s (default 1000000)")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds of real-time control (default 10)")
    parser.add_argument("--out", default="out/rig", help="output directory (frames log + session.json)")
    parser.add_argument("--seed", type=int, default=1, help="road seed sent with the reset (the plant process uses it)")
    parser.add_argument("--policy", choices=sorted(FIRMWARE_POLICIES), default="lqg")
    parser.add_argument("--drive-mode", choices=tuple(DRIVE_MODES), default=None,
                        help="play the vehicle: send EHA_VEHICLE with this drive mode every 100 ms (a bench rig "
                             "sends none); default: the firmware reads the peer's vehicle frames (the plant process "
                             "plays the vehicle)")
    add_firmware_argument(parser)
    parser.add_argument("--log-format", choices=("blf", "asc", "mf4"), default="blf",
                        help="frame log format; mf4 logs BLF while the session runs (the crash-safe log) and "
                             "writes frames.mf4 beside it at a clean stop")
    parser.add_argument("--spin-us", type=int, default=DEFAULT_SPIN_US,
                        help="busy-wait before each release, us (the rest of the period sleeps in receive)")
    parser.add_argument("--rt-priority", type=int, default=None, metavar="N",
                        help="run the loop at SCHED_FIFO priority N (1..99), as on a real-time HIL host; "
                             "without the privilege the run goes on under SCHED_OTHER and the record says so")
    parser.add_argument("--cpu", type=int, default=None, metavar="K", help="pin the loop to CPU K")
    add_live_arguments(parser)
    add_xcp_arguments(parser, "session")


def run(args: argparse.Namespace) -> int:
    interface = check_interface(args.interface)
    check_bitrate(args.bitrate)
    if not math.isfinite(args.duration) or not 0 < args.duration <= 3600:
        raise RigConfigError(f"--duration {args.duration}: expected 0 < S <= 3600 s")
    if not 0 <= args.spin_us < 1000:
        raise RigConfigError(f"--spin-us {args.spin_us}: expected 0..999 us (below the 1 ms period)")
    if not 0 <= args.seed <= 0xFFFF_FFFF:
        raise RigConfigError(f"--seed {args.seed}: expected 0..4294967295")
    ticks = int(round(args.duration * 1000))
    cfg = TransportConfig(kind="can", channel=args.channel, interface=interface, bitrate=args.bitrate)
    run_cfg = RealtimeRun(out_dir=args.out, ticks=ticks, transport=cfg, seed=args.seed,
                          policy=FIRMWARE_POLICIES[args.policy], firmware=args.firmware,
                          log_name="frames.asc" if args.log_format == "asc" else "frames.blf", spin_us=args.spin_us,
                          rt_priority=args.rt_priority, cpu=args.cpu,
                          vehicle_mode=DRIVE_MODES[args.drive_mode] if args.drive_mode else None)

    def progress(k: int) -> None:
        print(f"[rig] {k / 1000:.1f} / {ticks / 1000:.1f} s", file=sys.stderr, flush=True)

    RealtimeSched(args.rt_priority, args.cpu)  # checks the scheduling flags, as run_realtime does, before any start
    xcp = xcp_from_args(args, check_can_ids=dbc_xcp_can_ids)
    try:
        if getattr(xcp, "transport", None) == "can":
            xcp.announce = lambda url: print(announce_line(xcp, "the session's bus"), flush=True)
        elif xcp is not None:
            print(f"XCP {xcp.url} (A2L: eha a2l --out FILE)", flush=True)
        return run_with_live(args, "rig", lambda live: _run(args, run_cfg, interface, progress, live, xcp))
    finally:
        if xcp is not None:
            xcp.close()


def _run(args: argparse.Namespace, run_cfg: RealtimeRun, interface: str, progress, live, xcp=None) -> int:
    with stop_on_signals() as stop:
        try:
            outcome = run_realtime(run_cfg, progress=progress, stop=stop,
                                   live=live.session("rig") if live is not None else None, xcp=xcp,
                                   xcp_wait_s=args.xcp_wait)
        except TransportError as exc:
            print(f"eha rig: {exc}", file=sys.stderr)
            return 1
    if args.log_format == "mf4":
        mf4, counts = log_to_mf4(outcome.log_path)
        print(f"[rig] {counts['frames']} frames -> {mf4}", file=sys.stderr, flush=True)
    if not stop.requested and not outcome.record["peer_answering_at_end"]:
        print(f"eha rig: the rig stopped answering (no fresh EHA_SENSOR_A at the end of the run); "
              f"log {outcome.log_path}, record {outcome.record_path}", file=sys.stderr)
        return 1
    if stop.requested:
        s = outcome.record["stop"]
        print(f"eha rig: stopped by {s['reason'].upper()} at tick {s['at_tick']}; the rig was commanded to the "
              f"safe state; log {outcome.log_path}, record {outcome.record_path}", file=sys.stderr)
        return stop.exit_code()
    html = session_report(Path(args.out), outcome.record, outcome.session.period_deviation_us())
    t = outcome.record["timing"]
    m = outcome.record["metrics"]
    faults = [e for e in outcome.record["fault_events"] if e["source"] != "firmware" or e["fault"]]
    print(f"rig session: {m['ticks']} ticks over {interface} {args.channel}; "
          f"jitter p50 {t['period_jitter_us']['p50']:.0f} us, p99 {t['period_jitter_us']['p99']:.0f} us, "
          f"max {t['period_jitter_us']['max']:.0f} us; overruns {t['overrun_pct']:.2f} %; "
          f"fault events {len(faults)}; frames logged {m['frames_logged']}")
    sched = outcome.record.get("scheduling") or {}
    if sched:
        print(f"scheduling {sched['policy']} priority {sched['priority']} cpu {sched['cpu']}"
              + (f" (refused: {sched['refused']})" if sched["refused"] else ""))
    print(f"log {outcome.log_path}, record {outcome.record_path}, report {html}")
    return 0
