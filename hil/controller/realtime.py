"""Controller-side real-time session: the firmware tick on its own 1 kHz clock against a plant
that runs on its own clock (`python -m hil.plant_server --mode realtime`) or the bench rig.

    session = RealtimeSession(transport, Controller(), log=FrameLog("frames.blf"))
    session.start(seed=1)          # HIL_CTRL reset + start in real-time mode
    session.run(5000)              # 5 s of 1 kHz ticks
    session.stop()
    session.record()               # mode "realtime", metrics, timing statistics, fault events

or, with the log and the session record written: `run_realtime(RealtimeRun(...))` (what
`eha rig` and the bench use).

The loop, per period k (release time r_k = r_0 + k T, T = 1 ms):

    wait until r_k:  write the frames logged so far if the wait has slack (hil.wire.log.FrameLog.hold:
                     the BLF writer's deflate pauses never land in a tick; a sync that falls due
                     with no slack is done at the end of tick k instead, late or not),
                     receive frames (recv with a timeout of at most WAIT_SLICE_NS) until
                     r_k - spin, then a busy-wait
                     on time.perf_counter_ns() for the last `spin_us` (sleep alone wakes up
                     late by a scheduler quantum; spinning the whole period would take a core);
                     a frame that lands in the spin is handled in the next period's wait
    tick k:          controller.tick(hal), EHA_CMD (+ EHA_STATUS and EHA_ESTIMATE every 10th
                     tick)

python-can's slcan bus reads its serial port one byte at a time with the port's timeout (1 ms
by default), so a receive can overshoot its own timeout by up to 1 ms; on an slcan transport
the session lowers that port timeout to half the spin, so the wait ends before the release.

Frames go to the WireHal as they come (`expected_echo = None`: in real time every valid
EHA_SENSOR_A is new data); the HAL's E2E timeouts count in ticks as in lockstep, so a plant
that stops sending puts the firmware into its safe state after the same few ticks.

Timing measured (the session record's "timing"):

* period jitter: |(start_k - start_{k-1}) - T| for every tick, p50 / p99 / max in us;
* release lateness: start_k - r_k, p50 / p99 / max in us;
* overruns: ticks whose work ended after the next release r_{k+1}, and releases skipped
  because the loop fell more than a period behind (it then re-aligns to the clock, like the
  plant does, instead of bursting ticks). `overrun_pct` = (overruns + skipped) / ticks.

The firmware itself has no clock: time exists only here. Send failures never reach the tick:
a closed link sets `hal.link_down` (the firmware then reads HAL_ERROR) and is a fault event
in the record, as in the lockstep session.
"""

from __future__ import annotations

import gc
import os
import time
from array import array
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from firmware_py import constants as fw_constants
from hil.controller.livefeed import LiveFeed
from hil.controller.session import (
    FaultEvent,
    LockstepSession,
    SessionRun,
    attach_xcp,
    firmware_identity,
    new_controller,
)
from hil.host.rtsched import RealtimeSched, apply_realtime, host_cpu_ticks, percentile, restore, steal_pct
from hil.host.stopping import StopRequest
from hil.transport import Transport, TransportClosedError, TransportConfig, TransportError, open_transport
from hil.wire.busload import bus_load
from hil.wire.codec import FrameCodec
from hil.wire.log import REALTIME_CONTAINER_BYTES, FrameLog, write_session_record
from hil.wire.protocol import MODE_REALTIME

PERIOD_NS = 1_000_000
DEFAULT_SPIN_US = 200
# the log is written in a wait with at least this much time left before its wake-up: a drain of
# a few frames that completes a container costs ~0.2 ms (hil.wire.log.REALTIME_CONTAINER_BYTES)
LOG_DRAIN_SLACK_NS = 400_000
# the longest single blocking receive: a virtual CPU that idles longer than the hypervisor's
# halt polling (KVM: 200 us by default) is descheduled on the host, and ~1 % of its wake-ups then
# come 0.1-1 ms late (measured here over socketcand and serial, whose receives wait in one
# select; the slcan port timeout below already cut its waits into half-spin slices)
WAIT_SLICE_NS = 100_000
# the DAQ packets of a tick (hil.xcp) are sent in a wait with at least this much time left: a
# non-blocking send of a few packets to the loopback socket costs ~20 us
XCP_SEND_SLACK_NS = 200_000


def _fine_slcan_reads(transport: Transport, timeout_s: float) -> None:
    inner = getattr(transport, "inner", transport)  # through a hil.controller.faults.FaultTransport
    bus = getattr(inner, "bus", None)
    if getattr(inner, "interface", None) == "slcan" and bus is not None:
        port = bus.serialPortOrig
        if port.timeout is None or port.timeout > timeout_s:
            port.timeout = timeout_s
        if hasattr(port, "spin_s"):
            # hil.serial_urls' lockstep polling window: this loop sleeps until its own spin
            port.spin_s = 0.0


class RealtimeSession(LockstepSession):
    """The firmware at a fixed rate against a free-running plant."""

    mode = MODE_REALTIME

    def __init__(self, transport: Transport, controller, *, codec: FrameCodec | None = None,
                 log: FrameLog | None = None, reply_timeout_s: float = 2.0, period_ns: int = PERIOD_NS,
                 spin_us: int = DEFAULT_SPIN_US, vehicle_mode: int | None = None) -> None:
        super().__init__(transport, controller, codec=codec, log=log, reply_timeout_s=reply_timeout_s,
                         vehicle_mode=vehicle_mode)
        if period_ns <= 0 or not 0 <= spin_us * 1000 < period_ns:
            raise ValueError(f"period_ns {period_ns} must be > 0 and spin_us {spin_us} below it")
        self.period_ns = int(period_ns)
        self.spin_ns = int(spin_us) * 1000
        self.hal.expected_echo = None
        _fine_slcan_reads(transport, self.spin_ns / 2e9)
        # int64 ns per tick (8 bytes each, not a Python int object: an hour is 29 MB per array)
        self._starts = array("q")
        self._lateness = array("q")
        self.overruns = 0
        self.skipped = 0
        self.frames_per_tick_max = 0
        self.log_forced_drains = 0  # periods that ended writing the log, slack or not (FrameLog.must_drain)
        self.cpu_s = 0.0  # this process's CPU time in run(), spin included
        self.host_steal_pct = -1.0  # hypervisor steal over the last run() (hil.host.rtsched.steal_pct)
        self._xcp_origin_ns: int | None = None  # the first release: time 0 of the DAQ timestamps
        self._tick_start_ns = 0

    def start(self, seed: int | None = None) -> None:
        super().start(seed)
        self.hal.expected_echo = None  # LockstepSession.start set the lockstep expectation

    # -- waiting ------------------------------------------------------------------------------
    def _receive_until(self, deadline_ns: int) -> int:
        """Handle frames as they come until `deadline_ns - spin`, then spin to the deadline.
        Returns the number of frames handled."""
        n = 0
        recv = self.transport.recv
        clock = time.perf_counter_ns
        wake = deadline_ns - self.spin_ns
        log = self.log
        xcp = self.xcp
        while True:
            left = wake - clock()
            if left <= 0:
                break
            if log is not None and log.held and left >= LOG_DRAIN_SLACK_NS:
                log.drain()
                continue
            # the DAQ samples of the last tick, sent by this loop (no thread of its own competes with it)
            if xcp is not None and len(xcp.queue) and left >= XCP_SEND_SLACK_NS and xcp.send_dtos():
                continue
            msg = recv((left if left < WAIT_SLICE_NS else WAIT_SLICE_NS) / 1e9)
            if msg is not None:
                self._receive(msg)
                n += 1
        while clock() < deadline_ns:
            pass
        return n


    def _xcp_timestamp_us(self) -> int:
        """The DAQ timestamp of this tick in real time: its measured start after the first
        release, us (the clock the loop runs on)."""
        return (self._tick_start_ns - (self._xcp_origin_ns or self._tick_start_ns)) // 1000

    # -- the loop -----------------------------------------------------------------------------
    def tick(self) -> int:
        """One period's work (frames, firmware, commands) at the current time; returns the fault
        word. `run` calls it at each release time."""
        hal = self.hal
        fault = self._firmware_tick()
        k = self.tick_index
        if not hal.link_down:
            try:
                self._send_commands(k)
            except TransportClosedError as exc:
                hal.link_down = True
                self._record_link("link", str(exc))
            except TransportError as exc:
                self._record_link("device", str(exc))
        hal.next_tick()
        self.tick_index = k + 1
        return fault

    def _record_link(self, kind: str, detail: str) -> None:
        if kind != "link" or not self._link_reported:
            self._link_reported = self._link_reported or kind == "link"
            self.fault_events.append(FaultEvent(self.tick_index, self._last_fault, self._last_fault,
                                                source=kind, detail=detail))
        self.stats.error(kind, detail)

    def run(self, n_ticks: int, progress: Callable[[int], None] | None = None, progress_every: int = 1000,
            before_tick: Callable[[int], None] | None = None, stop: StopRequest | None = None) -> None:
        """`n_ticks` periods on the clock, or fewer when `stop` is requested (looked at once a
        period, before its release). `before_tick(k)` (fault drivers, tests) runs before the
        work of tick k, inside its period."""
        period = self.period_ns
        clock = time.perf_counter_ns
        gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.disable()  # a collection in the loop is a multi-millisecond stall
        if self.log is not None:
            self.log.hold()
        t_wall = time.perf_counter()
        cpu0 = time.process_time()
        host0 = host_cpu_ticks()
        try:
            release = clock() + period
            if self._xcp_origin_ns is None:
                self._xcp_origin_ns = release
            prev_start: int | None = None
            for _ in range(n_ticks):
                if stop is not None and stop.requested:
                    self.stop_info = {"reason": stop.reason, "at_tick": self.tick_index}
                    break
                if not self.hal.link_down:
                    try:
                        n = self._receive_until(release)
                        if n > self.frames_per_tick_max:
                            self.frames_per_tick_max = n
                    except TransportClosedError as exc:
                        self.hal.link_down = True
                        self._record_link("link", str(exc))
                    except TransportError as exc:
                        self.hal.a_error = True
                        self._record_link("device", str(exc))
                while clock() < release:
                    pass
                start = clock()
                self._lateness.append(start - release)
                if prev_start is not None:
                    self._starts.append(start - prev_start)
                prev_start = start
                self._tick_start_ns = start
                if before_tick is not None:
                    before_tick(self.tick_index)
                self.tick()
                if self.log is not None and self.log.must_drain:
                    # a sync due that no wait had the slack for (or HOLD_MAX_FRAMES held): the
                    # log wins over this period's deadline, and a late end counts as an overrun
                    self.log.drain()
                    self.log_forced_drains += 1
                if progress is not None and self.tick_index % progress_every == 0:
                    progress(self.tick_index)
                release += period
                end = clock()
                if end > release:
                    self.overruns += 1
                    behind = (end - release) // period
                    if behind >= 1:
                        # more than a whole period late: skip the lost releases and re-align
                        self.skipped += behind
                        release += behind * period
        finally:
            if self.log is not None:
                self.log.release()
            if gc_was_enabled:
                gc.enable()
            self.wall_s += time.perf_counter() - t_wall
            self.cpu_s += time.process_time() - cpu0
            self.host_steal_pct = steal_pct(host0, host_cpu_ticks())

    # -- record -------------------------------------------------------------------------------
    def period_deviation_us(self) -> list[float]:
        """Every measured period minus the nominal one, us, in tick order (the samples behind
        the record's period jitter, which is their absolute value)."""
        period = self.period_ns
        return [(d - period) / 1e3 for d in self._starts]

    def timing(self) -> dict:
        period = self.period_ns
        jitter = sorted(abs(d - period) for d in self._starts)
        late = sorted(self._lateness)
        ticks = len(self._lateness)
        return {
            "period_us": period / 1e3,
            "spin_us": self.spin_ns / 1e3,
            "ticks": ticks,
            "period_jitter_us": {"p50": percentile(jitter, 50) / 1e3, "p99": percentile(jitter, 99) / 1e3,
                                 "max": (jitter[-1] if jitter else 0) / 1e3},
            "release_lateness_us": {"p50": percentile(late, 50) / 1e3, "p99": percentile(late, 99) / 1e3,
                                    "max": (late[-1] if late else 0) / 1e3},
            "overruns": self.overruns,
            "skipped_releases": self.skipped,
            "overrun_pct": 100.0 * (self.overruns + self.skipped) / ticks if ticks else 0.0,
            "frames_per_tick_max": self.frames_per_tick_max,
            # periods that ended by writing the log because a sync fell due without slack
            # (docs/architecture.md#output-files): the sync wins over the deadline
            "log_forced_drains": self.log_forced_drains,
            # CPU per tick with the spin; on a loaded host the loop gets less than this per period
            "controller_cpu_us_per_tick": 1e6 * self.cpu_s / ticks if ticks else 0.0,
            "firmware_us_per_tick": 1e6 * self.firmware_s / ticks if ticks else 0.0,
            "host_load_avg_1min": os.getloadavg()[0],
            # the share of the machine's CPU time a hypervisor gave to others during the run:
            # above a few % the tails are the host's, whatever the policy (-1: not known)
            "host_steal_pct": self.host_steal_pct,
        }

    def metrics(self, control_period_s: float = 1e-3) -> dict:
        m = super().metrics(control_period_s)
        del m["lockstep_realtime_factor"]
        m["realtime_ratio"] = m["sim_time_s"] / self.wall_s if self.wall_s > 0 else 0.0
        return m

    def record(self) -> dict:
        rec = super().record()
        rec["mode"] = "realtime"
        rec["timing"] = self.timing()
        return rec


@dataclass(frozen=True, kw_only=True)
class RealtimeRun(SessionRun):
    """One real-time run against whatever answers on `transport` (the plant process in
    real-time mode, or the rig); out_dir, ticks, seed, policy, log_name: hil.controller.session.SessionRun."""

    transport: TransportConfig
    spin_us: int = DEFAULT_SPIN_US
    rt_priority: int | None = None  # SCHED_FIFO priority of this process for the run (hil.host.rtsched)
    cpu: int | None = None  # the CPU to pin this process to for the run
    # the DriveMode this session sends as the vehicle (a rig plays none); None: the peer's frames
    vehicle_mode: int | None = None


@dataclass(frozen=True)
class RealtimeOutcome:
    record: dict
    log_path: Path
    record_path: Path
    session: RealtimeSession


def run_realtime(run: RealtimeRun, progress: Callable[[int], None] | None = None,
                 extra_record: dict | None = None, stop: StopRequest | None = None, live=None, xcp=None,
                 xcp_wait_s: float = 0.0) -> RealtimeOutcome:
    """Open the transport, run the session with its BLF/ASC log, command the safe state, stop
    the peer, and write the session record (out_dir/session.json).

    The record is written when the run starts (`"status": "running"`) and again when it ends,
    however it ends: "complete", "stopped" (by `stop`, a signal: `"stop"` says which and at
    which tick) or "failed" (an error, which still propagates). A record that still says
    "running" belongs to a process that was killed; its frame log is readable up to its last
    drain (hil.wire.log).

    `live`: a hil.live.server.LiveChannel the session's display samples go to (docs/live.md).
    `xcp`: a hil.xcp.XcpEndpoint measuring the firmware (docs/xcp.md): in real time a full DAQ
    queue drops samples and counts them; `xcp_wait_s` as hil.controller.runner.run_lockstep."""
    sched = RealtimeSched(run.rt_priority, run.cpu)  # checked before anything is made or opened
    controller = new_controller(run.firmware, run.policy)  # a missing C build: before anything opens
    out = Path(run.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    xcp_can = xcp if getattr(xcp, "transport", "tcp") == "can" else None  # XCP on CAN: on this session's bus
    codec = FrameCodec(xcp_can_ids=xcp_can.ids if xcp_can is not None else None)
    link = open_transport(run.transport)
    if xcp_can is not None:
        cfg = run.transport
        xcp_can.joined(f"{cfg.interface or cfg.kind}:{cfg.channel}")
    log = FrameLog(out / run.log_name, container_bytes=REALTIME_CONTAINER_BYTES)
    t0 = time.time()
    session = RealtimeSession(link, controller, codec=codec, log=log, spin_us=run.spin_us,
                              vehicle_mode=run.vehicle_mode)
    identity = {
        "configuration": {**asdict(run), "transport": run.transport.to_dict(), "dbc": codec.dbc_path.name},
        "params_hash": fw_constants.PARAM_HASH,
        "calibration_hash": fw_constants.CALIBRATION_HASH,
        "design_hash": fw_constants.DESIGN_HASH,
        "firmware": firmware_identity(controller),
        "started_unix_s": t0,
        "bus_load_pct": bus_load(codec).load_pct,
        "log": str(log.path),
        **(extra_record or {}),
    }
    record_path = write_session_record(out / "session.json", {**identity, "status": "running"})
    feed = LiveFeed(live, session) if live is not None else None
    session.live = feed
    applied = None
    status = "failed"
    try:
        try:
            if xcp is not None:
                attach_xcp(session, xcp, lossless=False, inline_send=True, wait_s=xcp_wait_s)
            session.start(seed=run.seed)
            applied = apply_realtime(sched)
            try:
                session.run(run.ticks, progress=progress, stop=stop)
            finally:
                restore(applied)
                if xcp_can is not None:
                    xcp_can.server.send_queued()  # after the last tick: what the periods' budgets left
                elif xcp is not None:
                    xcp.slave.end_inline_send()  # the rest goes out from the server's own thread
        finally:
            session.send_safe_state()   # the rig's last command, however the loop ended
        session.stop()
        status = "stopped" if session.stop_info else "complete"
    finally:
        if feed is not None:
            feed.finish()
        if xcp_can is not None:
            xcp_can.server.bind(None)  # the bus closes with the session
        link.close()
        log.close()
        record = {**identity, "status": status, **session.record(), "acks": session.acks,
                  "scheduling": applied.to_dict() if applied is not None else None}
        if xcp is not None:
            record["xcp"] = xcp.record()
        write_session_record(record_path, record)
    return RealtimeOutcome(record, log.path, record_path, session)
