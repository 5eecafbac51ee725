"""The plant process: plant_sim's scalar plant behind the frames of hil/eha.dbc.

    python -m hil.plant_server --transport slcan|socketcand|serial [--port 0 | --pty] --params NAME|PATH
        --road C --speed 20 [--seed N] [--mode lockstep|realtime] [--duration S]
        [--supercap-initial-v V] [--log PATH.blf|.asc] [--truth PATH.csv] [--accept-timeout S]
        [--no-slcan-ack] [--fault NAME@START[-END] ...] [--substeps N] [--plant-fmu FILE.fmu [--fmu-map MAP.toml]]
    python -m hil.plant_server --mode bench ...   (force-characteristic bench test: hil.plant.bench_mode)

`--substeps N`: RK4 substeps of the scalar plant per 1 ms period (default DEFAULT_SUBSTEPS = 2,
or the smallest count RK4 is stable with for the parameter set when that is larger; the count
used is "substeps" in the STOPPED summary). The road is a zero-order hold at the period and the
fastest mode of the paper's sets is far below 1/h, so 2 substeps give the metrics of
plant_sim's default 10 within ~1e-6 relative (tests/hil/test_plant_substeps.py) at half the
step's cost.

`--plant-fmu FILE.fmu [--fmu-map MAP.toml]`: an FMU steps as the plant (hil.plant.fmu,
docs/fmi.md), all else as it is; STOPPED then has "plant_fmu" and "plant_fmu_error" (a failing
FMU call stops the run cleanly: reason "plant_fmu_error", exit 2).

`--fault` switches plant-side faults on for a window of plant steps (hil.controller.faults.PlantFaults:
frozen_sensor, adc_range, invalid_speed, overvoltage, serial_garbage); the STOPPED summary
then carries "faults" [args] and "fault_steps" (steps whose samples a fault changed).

It binds 127.0.0.1 only (or opens a pty pair) and speaks one client at a time:
`--transport slcan` emulates a serial CAN adapter (hil.plant.slcan) for
`can.Bus(interface="slcan", channel="socket://127.0.0.1:PORT")`; `--transport socketcand`
emulates a socketcand daemon (hil.plant.socketcand) for `can.Bus(interface="socketcand",
host="127.0.0.1", port=PORT, channel="can0")`; `--transport serial` speaks
the COBS + CRC-16 framing of hil.transport for `serial_for_url("socket://127.0.0.1:PORT")`.
With `--pty` either one is served on a pty pair instead (the client opens the slave path:
`can.Bus(interface="slcan", channel="/dev/pts/N")` is then exactly a USB-serial adapter's path).

Stdout protocol (one line each, flushed; everything else goes to stderr):

    PORT <n>               the TCP port bound on 127.0.0.1 (with --pty: `PTY <slave path>`)
    CONNECTED              a client was accepted
    STOPPED <json>         at exit: {"reason": "stop_frame"|"sigterm"|"peer_disconnected"|
                           "duration"|"accept_timeout", "steps", "sim_time_s", "frames_rx",
                           "frames_tx", "link_errors" {kind: n}, "e2e_errors", "missed_commands",
                           "late_steps" and "step_lateness_us" {p50, p99, max} (real time: how late each
                           step started after its 1 ms deadline), "last_errors" [...],
                           "last_e2e_errors" [...], "cpu_s_since_start"
                           (process CPU time since the start command), "log", "truth"}

Exit code 0 after any clean stop, 2 on bad input (bad flags, parameter file), 1 when no client
connected within --accept-timeout.

Protocol (DBC comments have the frame layout):

* HIL_CTRL reset(seed) rebuilds road (with that seed) and plant, step index 0; start sends the
  step-0 sensor frames (in real time: starts the 1 kHz clock); stop ends the process. Each is
  answered with HIL_ACK.
* Lockstep: each EHA_CMD is one control period: the plant applies it, steps, and answers with
  the frames due at the new step: EHA_SENSOR_B (every 10th step), HIL_DIAG (every 100th),
  then EHA_SENSOR_A, which closes the step. An EHA_CMD that fails the E2E check (CRC-8,
  alive counter) still counts as the period (so both sides stay in step) but its content is
  not used: the plant holds the last valid command, like a real actuator; it is counted in
  e2e_errors. A TickIndex that does not follow the previous one counts in missed_commands.
* Real time: after start the plant steps on its own monotonic 1 kHz clock with the latest
  valid command and keeps sending when commands stop.
* Bad input on the link (malformed SLCAN lines, truncated / bad CRC-16 serial frames, unknown
  ids, wrong DLC) is counted and reported, never fatal; everything logged stays in the log.

Deterministic: lockstep with the same flags and seed gives the same frames (the sensor noise
is seeded from the road seed).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import math
import sys
import time
from array import array
from dataclasses import dataclass
from typing import Callable

import can

from eha_common.errors import InputError
from hil.host.pollwait import DEFAULT_SPIN_S
from hil.host.rtsched import RealtimeSched, apply_realtime, percentile
from hil.plant.faults import PlantFaults
from hil.plant.fmu import FmuPlant, FmuRunError, PlantFmu, add_fmu_arguments, end_process, fmu_from_args
from hil.plant.link import (
    LinkListener,
    OneLineParser,
    add_link_arguments,
    check_link_arguments,
    open_link,
    out,
    positive_number,
    serve,
    startup_failed,
    stop_server_on_signals,
)
from hil.plant.truth import TRUTH_POS, write_truth_csv
from hil.transport import StreamEndpoint, TransportClosedError
from hil.wire.codec import DBC_PATH, FrameCodec, FrameCrcError, FrameError, SignalRangeError
from hil.wire.e2e import COUNTER_NONE, AliveCounters, E2EChecker, accepted
from hil.wire.log import REALTIME_CONTAINER_BYTES, FrameLog, log_format_of
from hil.wire.protocol import (
    ACK_DONE,
    ACK_REFUSED,
    CMD_RESET,
    CMD_START,
    CMD_STOP,
    CONTROL_PERIOD_S,
    DRIVE_MODES,
    HELLO_MATCH,
    HELLO_MISMATCH,
    MODE_LOCKSTEP,
    MODE_REALTIME,
    PLANT_FAULTS,
    drive_mode_at,
    parse_drive_modes,
    parse_plant_fault,
)
from plant_sim.eha import PlantCoefficients, max_stable_step_s
from plant_sim.params import ParamSet, load_params
from plant_sim.plant import ScalarPlant
from plant_sim.road import iso8608_road
from plant_sim.sensors import SensorModel

DEFAULT_SUBSTEPS = 2
CMD_TIMEOUT_TICKS = 3  # plant-side freshness of EHA_CMD, for the E2E check
# the actuator's watchdog: a plant (or rig) that has had no valid EHA_CMD for this many steps
# falls back to the passive load with both gates off, as a real actuator's watchdog would,
# and leaves that state on the next valid command
WATCHDOG_STEPS = 20
POLL_S = 0.05  # longest wait between checks of the stop flag
LOG_DRAIN_SLACK_S = 4e-4  # real time: the log is written in waits with this much left (hil.controller.realtime)
WAIT_SLICE_S = 1e-4  # real time: the longest blocking receive (hil.controller.realtime.WAIT_SLICE_NS says why)

MODES = {"lockstep": MODE_LOCKSTEP, "realtime": MODE_REALTIME}


SensorFilter = Callable[[int, list, int], tuple[list, int]]


@dataclass(frozen=True)
class PlantConfig:
    params: ParamSet
    road_class: str
    speed_m_s: float
    seed: int
    duration_s: float
    supercap_initial_v: float | None
    mode: int
    substeps: int = DEFAULT_SUBSTEPS
    fmu: PlantFmu | None = None   # the plant stepped by an FMU (hil.plant.fmu) instead of ScalarPlant
    # the vehicle's DriveMode from each plant step on (None: no vehicle frame): --drive-mode
    drive_modes: tuple = ((0, DRIVE_MODES["balanced"]),)


def default_substeps(params: ParamSet) -> int:
    """DEFAULT_SUBSTEPS, or the smallest count RK4 is stable with for `params` if larger."""
    h_max = max_stable_step_s(PlantCoefficients.from_params(params))
    return max(DEFAULT_SUBSTEPS, math.ceil(CONTROL_PERIOD_S / h_max))


class PlantServer:
    """One plant behind one endpoint. `run()` returns the stop reason."""

    def __init__(self, config: PlantConfig, *, codec: FrameCodec | None = None, record_truth: bool = False,
                 sensor_filter: SensorFilter | None = None, line_noise: Callable[[int], bytes] | None = None) -> None:
        """`sensor_filter(step, counts, speed_count) -> (counts, speed_count)` sits between the
        sensor model and the frames: the place for plant-side faults (frozen sensor, ADC out of
        range, invalid speed). The values it returns must still fit the DBC ranges (raw 0..4095,
        0..65535): the codec refuses anything else."""
        self.sensor_filter = sensor_filter
        self.line_noise = line_noise  # step -> raw bytes written onto the line before each of its frames
        self._step_noise = b""
        self.ep: StreamEndpoint | None = None
        self.cfg = config
        self.codec = codec or FrameCodec()
        self.log: FrameLog | None = None
        self.record_truth = record_truth
        self.counters = AliveCounters()
        self.stop_reason: str | None = None
        self.e2e_errors = 0
        self.missed_commands = 0
        self.watchdog_trips = 0     # times the watchdog took over
        self.watchdog_steps = 0     # steps run in its passive state
        self.shoot_through = 0      # commands with both gates on, refused (both opened)
        self.xcp_frames = 0         # XCP on CAN frames seen on the bus (passed by, not link errors)
        self.last_e2e_errors: collections.deque[str] = collections.deque(maxlen=16)
        self.cpu_at_start: float | None = None
        self.late_steps = 0  # real time: steps started more than one period late
        self.step_lateness_ns = array("q")  # real time: each step's start after its deadline (int64 ns)
        self.truth: list[tuple] = []
        self.fmu_error: str | None = None
        self.plant = None
        c = self.codec
        self._id_cmd = c.spec("EHA_CMD").frame_id
        self._id_ctrl = c.spec("HIL_CTRL").frame_id
        self._id_hello = c.spec("HIL_HELLO").frame_id
        self.controller_identity: dict | None = None   # what the controller's HIL_HELLO said
        self._b_every = c.spec("EHA_SENSOR_B").cycle_time_ms
        self._diag_every = c.spec("HIL_DIAG").cycle_time_ms
        self._vehicle_every = c.spec("EHA_VEHICLE").cycle_time_ms
        self.vehicle_frames = 0
        self._steps_limit = int(round(config.duration_s / CONTROL_PERIOD_S))
        gen = config.params.generator
        self._r_of_code = tuple(gen.digipot_resistance_ohm(code) for code in range(256))  # the 8-bit digipot
        self._code_of_r = {r: code for code, r in reversed(tuple(enumerate(self._r_of_code)))}  # first code of an R
        self._passive_code = min(range(256), key=lambda c: abs(self._r_of_code[c] - gen.passive_resistance_ohm))
        self._reset(config.seed)

    # -- plant ---------------------------------------------------------------------------
    def _reset(self, seed: int) -> None:
        cfg = self.cfg
        self.seed = seed
        road = iso8608_road(cfg.road_class, cfg.speed_m_s, cfg.duration_s, CONTROL_PERIOD_S, seed)
        if cfg.fmu is not None:
            if self.plant is not None:  # the previous run's instance
                self.plant.close()
            self.plant = FmuPlant(cfg.fmu, cfg.params, road, control_period_s=CONTROL_PERIOD_S,
                                  code_of_r=self._code_of_r, supercap_initial_v=cfg.supercap_initial_v)
        else:
            self.plant = ScalarPlant(cfg.params, road, control_period_s=CONTROL_PERIOD_S, substeps=cfg.substeps,
                                     supercap_initial_v=cfg.supercap_initial_v)
        self.sensors = SensorModel(seed=seed)
        self.step_index = 0
        self.started = False
        self.held = (self._r_of_code[255], False, False)
        self.held_code = 255
        self.last_cmd_step = 0      # the step of the last valid EHA_CMD (the watchdog's reference)
        self.in_watchdog = False
        self.cmd_echo = COUNTER_NONE
        self.last_tick: int | None = None
        self.cmd_checker = E2EChecker("EHA_CMD", timeout=CMD_TIMEOUT_TICKS, max_delta_counter=2)
        self.truth.clear()

    # -- frames out ----------------------------------------------------------------------
    def _send(self, msg: can.Message) -> None:
        if self._step_noise:
            # line noise ahead of every frame of the step (unbatched, so it lands in between)
            self.ep.stream.write_all(self._step_noise)
        self.ep.send(msg)
        if self.log is not None:
            self.log.tx(msg)

    def _send_named(self, name: str, values: dict) -> None:
        self._send(self.codec.encode(name, values, self.counters.next(name), scaling=False))

    def _send_sensors(self) -> None:
        # the plant's values without building its PlantOutputs (plant_sim.plant: advance / output_values)
        counts = self.sensors.adc_counts_of(self.plant)
        speed = self.sensors.speed_count(self.cfg.speed_m_s)
        step = self.step_index
        if self.sensor_filter is not None:
            counts, speed = self.sensor_filter(step, counts, speed)
        if self.line_noise is not None:
            self._step_noise = self.line_noise(step)
        if step % self._b_every == 0:
            self._send_named("EHA_SENSOR_B", {"AdcSupercapV": counts[3], "VehicleSpeed": speed,
                                              "PlantStep": step & 0xFFFFFF})
        if step % self._diag_every == 0:
            self._send_diag()
        if step % self._vehicle_every == 0:
            # the plant plays the vehicle: its drive-mode selection on the frame's cycle
            mode = drive_mode_at(self.cfg.drive_modes, step)
            if mode is not None:
                self._send_named("EHA_VEHICLE", {"DriveMode": mode})
                self.vehicle_frames += 1
        self._send_named("EHA_SENSOR_A", {"CmdEcho": self.cmd_echo, "AdcSprungAcc": counts[0],
                                          "AdcUnsprungAcc": counts[1], "AdcDeflection": counts[2],
                                          "AdcGenCurrent": counts[4]})
        self._step_noise = b""
        if self.record_truth:
            values = self.plant.output_values
            self.truth.append((step, self.held_code, int(self.held[1]), int(self.held[2]))
                              + tuple(values[i] for i in TRUTH_POS) + (self.plant.supercap_bank_v,))

    def _send_diag(self) -> None:
        sat = 0xFFFF
        self._send_named("HIL_DIAG", {"LinkErrors": min(self.ep.stats.error_count, sat),
                                      "E2eErrors": min(self.e2e_errors, sat),
                                      "MissedCommands": min(self.missed_commands, sat)})

    def _ack(self, command: int, result: int) -> None:
        self._send_named("HIL_ACK", {"AckedCommand": command, "AckMode": self.cfg.mode, "AckResult": result,
                                     "AckSeed": self.seed})

    # -- frames in -----------------------------------------------------------------------
    def _handle(self, msg: can.Message) -> None:
        if self.log is not None:
            self.log.rx(msg)
        fid = msg.arbitration_id
        if fid == self._id_cmd and not msg.is_extended_id:
            self._command(msg)
        elif fid == self._id_ctrl and not msg.is_extended_id:
            self._control(msg)
        elif fid == self._id_hello and not msg.is_extended_id:
            self._hello(msg)
        else:
            try:
                self.codec.check_frame(msg)  # status / estimate: checked, logged, not used
            except FrameCrcError as exc:
                self._e2e_error(str(exc))
            except FrameError as exc:
                if self.codec.is_xcp(msg):
                    self.xcp_frames += 1  # XCP on CAN between the controller and a master: not the plant's
                else:
                    self.ep.stats.count_error("frame", str(exc))

    def _e2e_error(self, detail: str) -> None:
        self.e2e_errors += 1
        self.last_e2e_errors.append(detail)

    def _command(self, msg: can.Message) -> None:
        if len(msg.data) >= 2:
            self.cmd_echo = msg.data[1] & 0x0F
        try:
            frame = self.codec.decode(msg, scaling=False)
        except (FrameCrcError, SignalRangeError) as exc:  # CRC-8 or alive counter 15
            self._e2e_error(str(exc))
            frame = None
        except FrameError as exc:  # wrong DLC / extended id on the command id
            self.ep.stats.count_error("frame", str(exc))
            frame = None
        if frame is not None:
            status = self.cmd_checker.check(frame.counter, self.step_index)
            if accepted(status):
                s = frame.signals
                code = s["DigipotCode"]
                gate_a, gate_b = bool(s["GateA"]), bool(s["GateB"])
                if gate_a and gate_b:
                    # shoot-through: both MOSFETs on would short the bank; the power stage opens both
                    self.shoot_through += 1
                    gate_a = gate_b = False
                self.held = (self._r_of_code[code], gate_a, gate_b)
                self.held_code = code
                self.last_cmd_step = self.step_index
                self.in_watchdog = False
                tick = s["TickIndex"]
                if self.last_tick is not None and tick != (self.last_tick + 1) & 0xFFFF:
                    self.missed_commands += (tick - self.last_tick - 1) & 0xFFFF
                self.last_tick = tick
            else:
                self._e2e_error(f"EHA_CMD alive counter {frame.counter}: {status.name}")
        if self.cfg.mode == MODE_LOCKSTEP and self.started:
            self._advance()

    def _advance(self) -> None:
        if self.step_index - self.last_cmd_step >= WATCHDOG_STEPS:
            if not self.in_watchdog:
                self.in_watchdog = True
                self.watchdog_trips += 1
            self.held = (self._r_of_code[self._passive_code], False, False)
            self.held_code = self._passive_code
        if self.in_watchdog:
            self.watchdog_steps += 1
        r, a, b = self.held
        try:
            self.plant.advance(r, a, b)
        except FmuRunError as exc:
            # a failing FMU stops the run cleanly: the steps so far stay in the log and the truth
            self.fmu_error = str(exc)
            self._ack(CMD_STOP, ACK_DONE)
            self.stop_reason = "plant_fmu_error"
            return
        self.step_index += 1
        with self.ep.batch() if self.line_noise is None else contextlib.nullcontext():
            self._send_sensors()
            if self.step_index >= self._steps_limit:
                self._ack(CMD_STOP, ACK_DONE)
                self.stop_reason = "duration"

    def _hello(self, msg: can.Message) -> None:
        """The controller's identity: answer with this plant's DBC hash and whether they match
        (the controller refuses to run on a mismatch; the plant records it either way)."""
        try:
            frame = self.codec.decode(msg, scaling=False)
        except FrameError as exc:
            self._e2e_error(str(exc))
            return
        theirs = f"{frame.signals['CtrlDbcHash']:08x}"
        match = theirs == self.codec.dbc_hash
        self.controller_identity = {"dbc_hash": theirs, "firmware_build": f"{frame.signals['CtrlFirmwareBuild']:04x}",
                                    "dbc_match": match}
        self._send_named("HIL_HELLO_ACK", {"HelloResult": HELLO_MATCH if match else HELLO_MISMATCH,
                                           "PlantDbcHash": int(self.codec.dbc_hash, 16)})

    def _control(self, msg: can.Message) -> None:
        try:
            frame = self.codec.decode(msg, scaling=False)
        except FrameError as exc:
            self._e2e_error(str(exc))
            return
        cmd, mode, seed = frame.signals["Command"], frame.signals["Mode"], frame.signals["Seed"]
        if mode != self.cfg.mode:
            self._ack(cmd, ACK_REFUSED)  # the mode is fixed by the command line
        elif cmd == CMD_RESET:
            self._reset(seed)
            self._ack(cmd, ACK_DONE)
        elif cmd == CMD_START:
            self._ack(cmd, ACK_DONE)
            if not self.started:
                self.started = True
                self.cpu_at_start = time.process_time()
                self._send_sensors()
        elif cmd == CMD_STOP:
            self._ack(cmd, ACK_DONE)
            self.stop_reason = "stop_frame"
        else:
            self._ack(cmd, ACK_REFUSED)

    # -- loops ---------------------------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason

    def attach(self, endpoint: StreamEndpoint, log: FrameLog | None = None) -> None:
        self.ep = endpoint
        self.log = log
        if self.cfg.mode == MODE_LOCKSTEP:
            endpoint.spin_s = DEFAULT_SPIN_S  # the next command is due within a tick

    def run(self) -> str:
        try:
            if self.cfg.mode == MODE_LOCKSTEP:
                self._run_lockstep()
            else:
                self._run_realtime()
        except TransportClosedError:
            self.request_stop("peer_disconnected")
        return self.stop_reason or "peer_disconnected"

    def _run_lockstep(self) -> None:
        recv, handle = self.ep.recv, self._handle
        while self.stop_reason is None:
            msg = recv(POLL_S)
            if msg is not None:
                handle(msg)

    def _run_realtime(self) -> None:
        recv, handle = self.ep.recv, self._handle
        log = self.log
        if log is not None:
            log.hold()  # written in the slack of a period (hil.wire.log.FrameLog.hold), never in a step
        next_t = None
        while self.stop_reason is None:
            if not self.started:
                msg = recv(POLL_S)
                if msg is not None:
                    handle(msg)
                next_t = time.monotonic() + CONTROL_PERIOD_S
                continue
            left = next_t - time.monotonic()
            if left > 0:
                if log is not None and log.held and left >= LOG_DRAIN_SLACK_S:
                    log.drain()
                    continue
                msg = recv(min(left, WAIT_SLICE_S))
                if msg is not None:
                    handle(msg)
                continue
            if -left > CONTROL_PERIOD_S:
                self.late_steps += 1  # started more than one period after its deadline
            self.step_lateness_ns.append(int(-left * 1e9))
            self._advance()
            if log is not None and log.must_drain:
                log.drain()  # a sync due with no slack, or HOLD_MAX_FRAMES held: the log wins over the deadline
            next_t += CONTROL_PERIOD_S
            if next_t < time.monotonic() - 0.1:
                next_t = time.monotonic()  # fell far behind (host stalled): do not burst

    def _lateness_us(self) -> dict:
        late = sorted(self.step_lateness_ns)
        return {"p50": percentile(late, 50) / 1e3, "p99": percentile(late, 99) / 1e3,
                "max": (late[-1] if late else 0) / 1e3}

    def summary(self) -> dict:
        st = self.ep.stats
        return {"reason": self.stop_reason, "steps": self.step_index,
                "sim_time_s": round(self.step_index * CONTROL_PERIOD_S, 6), "frames_rx": st.rx_frames,
                "frames_tx": st.tx_frames, "link_errors": dict(st.errors), "e2e_errors": self.e2e_errors,
                "missed_commands": self.missed_commands, "late_steps": self.late_steps,
                "dbc_hash": self.codec.dbc_hash, "controller": self.controller_identity,
                "watchdog_trips": self.watchdog_trips, "watchdog_steps": self.watchdog_steps,
                "watchdog_after_steps": WATCHDOG_STEPS, "shoot_through": self.shoot_through,
                "vehicle_frames": self.vehicle_frames, "xcp_frames": self.xcp_frames,
                "step_lateness_us": self._lateness_us(),
                "substeps": self.cfg.substeps if self.cfg.fmu is None else None,
                "last_errors": list(st.last_errors),
                "last_e2e_errors": list(self.last_e2e_errors),
                "cpu_s_since_start": (round(time.process_time() - self.cpu_at_start, 6)
                                      if self.cpu_at_start is not None else 0.0)}


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog="python -m hil.plant_server", description="Simulated EHA plant behind the HIL "
                                                                                "wire.")
    add_link_arguments(ap)
    ap.add_argument("--pty", action="store_true", help="open a pty pair instead of a TCP port and print its slave path")
    ap.add_argument("--road", default="C", help="ISO 8608 road class A..E")
    ap.add_argument("--speed", type=positive_number, default=20.0, help="vehicle speed, m/s")
    ap.add_argument("--seed", type=int, default=0, help="road and sensor-noise seed")
    ap.add_argument("--mode", choices=tuple(MODES), default="lockstep")
    ap.add_argument("--duration", type=positive_number, default=60.0, help="road length and run limit, simulated s")
    ap.add_argument("--supercap-initial-v", type=float, default=None)
    ap.add_argument("--truth", default=None, help="CSV of the plant's physical outputs per step, written at exit")
    ap.add_argument("--substeps", type=int, default=None,
                    help=f"RK4 substeps per 1 ms period (default {DEFAULT_SUBSTEPS}, more if the set needs them to be "
                         f"stable)")
    ap.add_argument("--fault", action="append", default=[], metavar="NAME@START[-END]",
                    help=f"plant-side fault over plant steps START..END-1 (repeatable): {', '.join(PLANT_FAULTS)}")
    ap.add_argument("--drive-mode", default="balanced", metavar="MODE[@STEP][,...]",
                    help="the vehicle's drive mode on EHA_VEHICLE from plant step STEP on: comfort, balanced "
                         "(default), harvest, a raw DriveMode value 0..15, or none (no vehicle frame)")
    ap.add_argument("--rt-priority", type=int, default=None, metavar="N",
                    help="real-time mode: run at SCHED_FIFO priority N (1..99; refused by the kernel without "
                         "CAP_SYS_NICE: then SCHED_OTHER, said in the STOPPED summary)")
    ap.add_argument("--cpu", type=int, default=None, metavar="K", help="pin the process to CPU K")
    add_fmu_arguments(ap)
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    from hil.plant import bench_mode  # the bench-test mode (--mode bench) has its own module and flags
    if bench_mode.wants_bench(argv):
        return bench_mode.plant_main(argv)
    args = build_parser().parse_args(argv)
    try:
        check_link_arguments(args)
        params = load_params(args.params)
        vmax = params.storage.supercap_max_v
        if args.supercap_initial_v is not None and not 0.0 <= args.supercap_initial_v <= vmax:
            raise InputError(f"--supercap-initial-v {args.supercap_initial_v!r}: expected 0 <= V <= {vmax:g} V "
                             f"(the bank's supercap_max_v)")
        if args.substeps is not None and args.substeps < 1:
            raise InputError(f"--substeps: an integer >= 1 expected, got {args.substeps}")
        speed_max = next(s.maximum for s in FrameCodec().spec("EHA_SENSOR_B").signals if s.name == "VehicleSpeed")
        if args.speed > speed_max:
            raise InputError(f"--speed {args.speed!r}: expected at most {speed_max:g} m/s (EHA_SENSOR_B's "
                             f"VehicleSpeed range in the DBC)")
        fmu = fmu_from_args(args, "road", substeps=args.substeps)
        config = PlantConfig(params=params, road_class=args.road, speed_m_s=args.speed,
                             seed=args.seed, duration_s=args.duration, supercap_initial_v=args.supercap_initial_v,
                             mode=MODES[args.mode],
                             substeps=args.substeps if args.substeps is not None else default_substeps(params),
                             fmu=fmu, drive_modes=parse_drive_modes(args.drive_mode))
        faults = PlantFaults([parse_plant_fault(f) for f in args.fault], seed=args.seed) if args.fault else None
        # the plant is built before binding: a bad road class or voltage is exit 2, not a hang
        codec = FrameCodec(args.dbc or DBC_PATH, xcp_can_ids=args.xcp_can_ids)
        server = PlantServer(config, codec=codec, record_truth=bool(args.truth),
                             sensor_filter=faults.sensor_filter if faults else None,
                             line_noise=faults.line_noise if faults else None)
        if faults:   # the injected over-voltage reads a bank at 10.6 V with the step's ESR lift
            faults.lift_of = lambda: (server.plant.outputs.supercap_voltage_v - server.plant.supercap_bank_v
                                      if server.plant.supercap_bank_v is not None else 0.0)
        if args.log:
            log_format_of(args.log)
        if args.rt_priority is not None and config.mode != MODE_REALTIME:
            raise InputError("--rt-priority: only with --mode realtime (a lockstep plant polls its link "
                             "and would run into the kernel's real-time throttling)")
        sched = RealtimeSched(args.rt_priority, args.cpu)
    except FmuRunError as exc:   # the FMU refused its first instance or outputs
        return startup_failed(InputError(str(exc)))
    except InputError as exc:
        return startup_failed(exc)
    try:
        link = LinkListener(args.port, pty=args.pty)
    except OSError as exc:
        return startup_failed(exc, args.port)
    stopped_by = stop_server_on_signals(server)
    stream = link.accept(args.accept_timeout, keep_listening=args.max_clients > 1)
    if stream is None:
        return 1
    applied = apply_realtime(sched) if sched.requested else None
    summary = serve(server, open_link(args.transport, link, stream, args), args.log,
                    log_container_bytes=REALTIME_CONTAINER_BYTES if config.mode == MODE_REALTIME else None)
    if applied is not None:
        summary["scheduling"] = applied.to_dict()
    if args.truth:
        write_truth_csv(args.truth, server.truth)
        summary["truth"] = args.truth
    if faults is not None:
        summary["faults"] = [spec.to_arg() for spec in faults.specs]
        summary["fault_steps"] = faults.applied_steps
    if config.fmu is not None:
        summary.update(plant_fmu=config.fmu.describe(), plant_fmu_error=server.fmu_error)
        server.plant.close()
    out("STOPPED " + json.dumps(summary))
    if server.fmu_error is not None:
        print(f"plant_server: {server.fmu_error}", file=sys.stderr, flush=True)
        return 2
    # a run ended by a signal exits as the shell expects (128 + N) once its log and summary are out
    return 128 + stopped_by[0] if stopped_by else 0


if __name__ == "__main__":
    end_process(main())
