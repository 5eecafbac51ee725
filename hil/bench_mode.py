"""The bench-test mode of the HIL wire, both sides: the plant process as the rig (vibration
table + DAQ, plant_sim.bench.BenchPlant) and the controller's bench session that drives it and
logs the DAQ frames for `eha log2csv` / `eha discrepancy`.

Plant side, `python -m hil.plant_server --mode bench ...` (dispatched here by plant_server):

    --transport slcan|socketcand|serial [--port 0] --params NAME|PATH [--seed N]
    [--segments F:A:D[,F:A:D...]] [--effect NAME=VALUE ...] [--force-noise-n SIGMA]
    [--log PATH.blf|.asc] [--accept-timeout S] [--no-slcan-ack]

* `--segments` frequency_hz:amplitude_m:duration_s of each sine segment of the imposed
  displacement (the duration must be a whole number of periods: nothing is rounded behind the
  caller's back); default plant_sim.bench.SWEEP_16S.
* `--effect NAME=VALUE` (repeatable) switches a plant-side effect on: NAME is a field of
  plant_sim.params.EffectsParams (coulomb_friction_n, force_offset_n, ...), validated through
  ParamSet.with_values(effects=...). Unknown names and bad values exit 2 naming them.
* `--force-noise-n` the load cell's noise, N RMS (seeded by --seed; default 0).

Stepping: the lockstep contract of the road mode (HIL_CTRL Mode 0): reset / start / stop are
answered with HIL_ACK; start sends the DAQ sample of t = 0; each EHA_CMD is one DAQ period:
its digipot code sets the generator load (generator.digipot_resistance_ohm) and the plant
answers with the next EHA_DAQ sample (and HIL_DIAG every 100th sample). An EHA_CMD that fails
the E2E check (or has the wrong DLC) still counts as the period, but the load is held. After the last sample of the
profile the plant sends an unsolicited HIL_ACK(stop) (as the road mode at --duration; just
ahead of that sample, in the same batch) and waits for the stop frame; commands after the end are counted (`commands_after_end`), not answered.
No EHA_SENSOR_A/B frames are sent in this mode (hil.busload mode "bench").

A DAQ value outside its DBC range is sent at the range limit with DaqSaturated = 1 and counted
(`daq_saturated` in the STOPPED summary): a saturated sensor, flagged, never silent.

Controller side: `run_bench(BenchRun(...))` spawns that plant (hil.spawn), opens the transport
(hil.transport), sends a fixed digipot code every period, and writes every frame both
directions to a BLF (hil.log.FrameLog) and the session record.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import can
import numpy as np

from hil.busload import bus_load
from hil.codec import (AliveCounters, E2EChecker, FrameCodec, FrameCrcError, FrameError,
                       SignalRangeError, accepted)
from hil.log import FrameLog, log_format_of, write_session_record
from hil.spawn import PlantProcess
from hil.plant_link import LinkListener, add_link_arguments, check_link_arguments, open_endpoint, out, serve, startup_failed
from hil.transport import StreamEndpoint, TransportClosedError, TransportConfig, TransportError, open_transport
from plant_sim.bench import SWEEP_16S, BenchPlant, SineSegment, check_segments
from plant_sim.errors import InputError
from plant_sim.params import EffectsParams, ParamSet, load_params

DAQ_PERIOD_S = 1e-3
POLL_S = 0.05
CMD_TIMEOUT_TICKS = 3
CMD_RESET, CMD_START, CMD_STOP = 1, 2, 3
MODE_LOCKSTEP = 0  # HIL_CTRL Mode: bench mode steps like lockstep
DAQ = "EHA_DAQ"
DAQ_SIGNALS = ("DaqDisplacement", "DaqForce", "DaqCurrent")
#: the defaults of `eha log2csv` (tools/log2csv.py) for a bench log of this wire
LOG2CSV_DEFAULTS = {"message": DAQ, "displacement": "DaqDisplacement", "force": "DaqForce",
                    "current": "DaqCurrent", "step": "DaqStep", "sample_period_s": DAQ_PERIOD_S}


class BenchArgumentError(InputError):
    """A bad bench-mode flag; the message names the flag and the value."""


def parse_segments(text: str) -> tuple[SineSegment, ...]:
    """`F:A:D,F:A:D` (Hz, m, s) -> sine segments; D must be a whole number of periods."""
    segments = []
    for i, part in enumerate(p.strip() for p in text.split(",")):
        fields = part.split(":")
        if len(fields) != 3:
            raise BenchArgumentError(f"--segments: segment {i} {part!r}: expected frequency_hz:amplitude_m:duration_s")
        try:
            f, a, d = (float(x) for x in fields)
        except ValueError:
            raise BenchArgumentError(f"--segments: segment {i} {part!r}: expected three numbers") from None
        if not all(math.isfinite(v) for v in (f, a, d)) or f <= 0 or d <= 0:
            raise BenchArgumentError(f"--segments: segment {i} {part!r}: expected finite frequency and duration > 0")
        cycles = f * d
        if abs(cycles - round(cycles)) > 1e-6 or round(cycles) < 1:
            raise BenchArgumentError(f"--segments: segment {i} {part!r}: duration {d:g} s is {cycles:g} periods of "
                                     f"{f:g} Hz; expected a whole number >= 1")
        segments.append(SineSegment(f, a, int(round(cycles))))
    try:
        check_segments(segments)
    except InputError as exc:
        raise BenchArgumentError(f"--segments {text!r}: {exc}") from None
    return tuple(segments)


def parse_effects(items: Sequence[str]) -> dict[str, float]:
    """`NAME=VALUE` items -> {name: value} (validated later by ParamSet.with_values)."""
    known = tuple(EffectsParams.__dataclass_fields__)
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise BenchArgumentError(f"--effect {item!r}: expected NAME=VALUE with NAME one of {', '.join(known)}")
        if name not in known:
            raise BenchArgumentError(f"--effect {item!r}: unknown effect {name!r}; expected one of {', '.join(known)}")
        if name in out:
            raise BenchArgumentError(f"--effect {item!r}: {name} given twice")
        try:
            out[name] = float(value)
        except ValueError:
            raise BenchArgumentError(f"--effect {item!r}: value {value!r} is not a number") from None
    return out


def with_effects(params: ParamSet, effects: dict[str, float]) -> ParamSet:
    if not effects:
        return params
    try:
        return params.with_values(effects=effects)
    except InputError as exc:
        raise BenchArgumentError(f"--effect: {exc}") from None


# -- plant side ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class BenchConfig:
    params: ParamSet
    segments: tuple[SineSegment, ...] = SWEEP_16S
    seed: int = 0
    force_noise_n: float = 0.0


class BenchServer:
    """The rig behind one endpoint: BenchPlant stepped once per EHA_CMD. `run()` returns the
    stop reason."""

    def __init__(self, config: BenchConfig, *, codec: FrameCodec | None = None) -> None:
        self.cfg = config
        self.codec = codec or FrameCodec()
        c = self.codec
        self._id_cmd = c.spec("EHA_CMD").frame_id
        self._id_ctrl = c.spec("HIL_CTRL").frame_id
        self._diag_every = c.spec("HIL_DIAG").cycle_time_ms
        daq = c.spec(DAQ)
        self._daq = {s.name: s for s in daq.signals}
        self._step_bits = self._daq["DaqStep"].raw_max + 1
        self.ep: StreamEndpoint | None = None
        self.log: FrameLog | None = None
        self.counters = AliveCounters()
        self.stop_reason: str | None = None
        self.e2e_errors = 0
        self.missed_commands = 0
        self.commands_after_end = 0
        self.daq_saturated = 0
        self.last_e2e_errors: list[str] = []
        self.resistances: set[float] = set()
        self._reset(config.seed)

    def _reset(self, seed: int) -> None:
        self.seed = seed
        gen = self.cfg.params.generator
        self.held_code = 255
        self.plant = BenchPlant(self.cfg.params, self.cfg.segments, sample_period_s=DAQ_PERIOD_S,
                                load_resistance_ohm=gen.digipot_resistance_ohm(self.held_code))
        self.rng = np.random.default_rng(seed)
        self.samples_sent = 0
        self.started = False
        self.finished = False
        self.last_tick: int | None = None
        self.cmd_checker = E2EChecker("EHA_CMD", timeout=CMD_TIMEOUT_TICKS, max_delta_counter=2)

    # -- frames out ------------------------------------------------------------------------
    def _send(self, name: str, values: dict) -> None:
        msg = self.codec.encode(name, values, self.counters.next(name), scaling=False)
        self.ep.send(msg)
        if self.log is not None:
            self.log.tx(msg)

    def _ack(self, command: int, result: int) -> None:
        self._send("HIL_ACK", {"AckedCommand": command, "AckMode": MODE_LOCKSTEP, "AckResult": result,
                               "AckSeed": self.seed})

    def _raw(self, name: str, value: float) -> tuple[int, bool]:
        s = self._daq[name]
        raw = round(value / s.scale)
        if raw < s.raw_min:
            return s.raw_min, True
        if raw > s.raw_max:
            return s.raw_max, True
        return raw, False

    def _send_sample(self) -> None:
        k = self.samples_sent
        smp = self.plant.step()
        force = smp.force_n
        if self.cfg.force_noise_n > 0:
            force += float(self.rng.normal(0.0, self.cfg.force_noise_n))
        values, saturated = {}, False
        for name, v in zip(DAQ_SIGNALS, (smp.displacement_m, force, smp.current_a)):
            values[name], sat = self._raw(name, v)
            saturated |= sat
        self.daq_saturated += saturated
        values["DaqSaturated"] = int(saturated)
        values["DaqStep"] = k % self._step_bits
        if k % self._diag_every == 0:
            sat16 = 0xFFFF
            self._send("HIL_DIAG", {"LinkErrors": min(self.ep.stats.error_count, sat16),
                                    "E2eErrors": min(self.e2e_errors, sat16),
                                    "MissedCommands": min(self.missed_commands, sat16)})
        if self.plant.done:
            # the profile is over: announced ahead of its last sample (same batch), so the
            # session knows not to send another command once that sample is in
            self.finished = True
            self._ack(CMD_STOP, 0)
        self._send(DAQ, values)
        self.samples_sent += 1

    # -- frames in -------------------------------------------------------------------------
    def _e2e_error(self, detail: str) -> None:
        self.e2e_errors += 1
        self.last_e2e_errors = (self.last_e2e_errors + [detail])[-16:]

    def _handle(self, msg: can.Message) -> None:
        if self.log is not None:
            self.log.rx(msg)
        if msg.is_extended_id or msg.arbitration_id not in (self._id_cmd, self._id_ctrl):
            try:
                self.codec.check_frame(msg)
            except FrameCrcError as exc:
                self._e2e_error(str(exc))
            except FrameError as exc:
                self.ep.stats.count_error("frame", str(exc))
            return
        try:
            frame = self.codec.decode(msg, scaling=False)
        except (FrameCrcError, SignalRangeError) as exc:
            self._e2e_error(str(exc))
            frame = None
        except FrameError as exc:  # wrong DLC: on the command id it still counts as the period
            self.ep.stats.count_error("frame", str(exc))
            frame = None
        if msg.arbitration_id == self._id_ctrl:
            if frame is not None:
                self._control(frame.signals)
            return
        self._command(frame)

    def _command(self, frame) -> None:
        if frame is not None:
            status = self.cmd_checker.check(frame.counter, self.samples_sent)
            if accepted(status):
                code = frame.signals["DigipotCode"]
                if code != self.held_code:
                    self.held_code = code
                    self.plant.set_load_resistance(self.cfg.params.generator.digipot_resistance_ohm(code))
                tick = frame.signals["TickIndex"]
                if self.last_tick is not None and tick != (self.last_tick + 1) & 0xFFFF:
                    self.missed_commands += (tick - self.last_tick - 1) & 0xFFFF
                self.last_tick = tick
            else:
                self._e2e_error(f"EHA_CMD alive counter {frame.counter}: {status.name}")
        if not self.started:
            return
        if self.finished:
            self.commands_after_end += 1
            return
        self.resistances.add(self.plant.load_resistance_ohm)
        with self.ep.batch():
            self._send_sample()

    def _control(self, s: dict) -> None:
        cmd, mode = s["Command"], s["Mode"]
        if mode != MODE_LOCKSTEP:
            self._ack(cmd, 1)
        elif cmd == CMD_RESET:
            self._reset(s["Seed"])
            self._ack(cmd, 0)
        elif cmd == CMD_START:
            self._ack(cmd, 0)
            if not self.started:
                self.started = True
                self.resistances.add(self.plant.load_resistance_ohm)
                with self.ep.batch():
                    self._send_sample()
        elif cmd == CMD_STOP:
            self._ack(cmd, 0)
            self.stop_reason = "stop_frame"
        else:
            self._ack(cmd, 1)

    # -- loop ------------------------------------------------------------------------------
    def attach(self, endpoint: StreamEndpoint, log: FrameLog | None = None) -> None:
        self.ep, self.log = endpoint, log

    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason

    def run(self) -> str:
        recv, handle = self.ep.recv, self._handle
        try:
            while self.stop_reason is None:
                msg = recv(POLL_S)
                if msg is not None:
                    handle(msg)
        except TransportClosedError:
            self.request_stop("peer_disconnected")
        return self.stop_reason or "peer_disconnected"

    def summary(self) -> dict:
        st = self.ep.stats
        return {"reason": self.stop_reason, "mode": "bench", "steps": self.samples_sent,
                "samples": self.samples_sent, "profile_samples": self.plant.n_samples,
                "sim_time_s": round(self.samples_sent * DAQ_PERIOD_S, 6), "frames_rx": st.rx_frames,
                "frames_tx": st.tx_frames, "link_errors": dict(st.errors), "e2e_errors": self.e2e_errors,
                "missed_commands": self.missed_commands, "commands_after_end": self.commands_after_end,
                "daq_saturated": self.daq_saturated, "load_resistances_ohm": sorted(self.resistances),
                "effects": {k: v for k, v in asdict(self.cfg.params.effects).items() if v},
                "segments": [asdict(s) for s in self.cfg.segments], "last_errors": list(st.last_errors),
                "last_e2e_errors": list(self.last_e2e_errors)}


def _nonneg(text: str) -> float:
    v = float(text)
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m hil.plant_server --mode bench",
                                 description="Simulated force-characteristic bench test behind the HIL wire.")
    ap.add_argument("--mode", choices=("bench",), required=True)
    add_link_arguments(ap)
    ap.add_argument("--seed", type=int, default=0, help="load-cell noise seed")
    ap.add_argument("--segments", default=None, metavar="F:A:D[,F:A:D...]",
                    help="sine segments frequency_hz:amplitude_m:duration_s (default: the 16 s sweep)")
    ap.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE",
                    help=f"plant-side effect size (repeatable): {', '.join(EffectsParams.__dataclass_fields__)}")
    ap.add_argument("--force-noise-n", type=_nonneg, default=0.0, help="load-cell noise, N RMS")
    return ap


def plant_main(argv: list[str]) -> int:
    """`python -m hil.plant_server --mode bench ...` (same stdout protocol and exit codes)."""
    args = build_parser().parse_args(argv)
    try:
        check_link_arguments(args)
        segments = parse_segments(args.segments) if args.segments is not None else SWEEP_16S
        params = with_effects(load_params(args.params), parse_effects(args.effect))
        server = BenchServer(BenchConfig(params, segments, args.seed, args.force_noise_n))
        if args.log:
            log_format_of(args.log)
    except InputError as exc:
        return startup_failed(exc)
    try:
        link = LinkListener(args.port)
    except OSError as exc:
        return startup_failed(exc, args.port)
    signal.signal(signal.SIGTERM, lambda signum, frame: server.request_stop("sigterm"))
    stream = link.accept(args.accept_timeout)
    if stream is None:
        return 1
    summary = serve(server, open_endpoint(args.transport, stream, ack_transmit=not args.no_slcan_ack), args.log)
    out("STOPPED " + json.dumps(summary))
    return 0


def wants_bench(argv: Sequence[str]) -> bool:
    """Whether a plant_server command line asks for the bench mode (`--mode bench`)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--mode")
    known, _ = pre.parse_known_args(list(argv))
    return known.mode == "bench"


# -- controller side ----------------------------------------------------------------------------
class BenchSessionError(TransportError):
    pass


@dataclass(frozen=True)
class BenchRun:
    out_dir: str
    segments: str | None = None  # --segments text; None = the plant's default sweep
    effects: tuple[str, ...] = ()  # --effect NAME=VALUE items
    digipot_code: int = 128
    params: str = "paper_table1"
    transport: str = "slcan"
    seed: int = 1
    force_noise_n: float = 0.0
    log_name: str = "frames.blf"
    reply_timeout_s: float = 5.0
    max_samples: int = 200_000  # bound on the loop whatever the plant does


@dataclass
class BenchOutcome:
    record: dict
    log_path: Path
    record_path: Path
    plant_lines: list[str] = field(default_factory=list)


class BenchSession:
    """The controller end of a bench test: one EHA_CMD with a fixed digipot code per DAQ
    sample, until the plant says the profile is over."""

    def __init__(self, transport, *, codec: FrameCodec, log: FrameLog | None, digipot_code: int,
                 reply_timeout_s: float) -> None:
        self.transport, self.codec, self.log = transport, codec, log
        self.code = digipot_code
        self.reply_timeout_s = reply_timeout_s
        self.counters = AliveCounters()
        self._ids = {s.frame_id: s.name for s in codec.specs}
        self.daq_check = E2EChecker(DAQ, timeout=CMD_TIMEOUT_TICKS)
        self.samples = 0
        self.step_errors = 0
        self.saturated = 0
        self.e2e_errors = 0
        self.frame_errors = 0
        self.tick = 0
        self.ended = False
        self.acks: list[dict] = []
        self.plant_diag: dict = {}
        self.last_errors: list[str] = []
        self.wall_s = 0.0
        self._step_mod = next(s.raw_max for s in codec.spec(DAQ).signals if s.name == "DaqStep") + 1

    def _send(self, name: str, values: dict) -> None:
        msg = self.codec.encode(name, values, self.counters.next(name), scaling=False)
        self.transport.send(msg)
        if self.log is not None:
            self.log.tx(msg)

    def _error(self, detail: str) -> None:
        self.last_errors = (self.last_errors + [detail])[-16:]

    def _receive(self) -> str | None:
        """One frame (logged, checked, dispatched); its name, None if rejected; raises on timeout."""
        msg = self.transport.recv(self.reply_timeout_s)
        if msg is None:
            raise BenchSessionError(f"bench session: nothing from the plant within {self.reply_timeout_s} s "
                                    f"(after {self.samples} DAQ samples)")
        if self.log is not None:
            self.log.rx(msg)
        try:
            frame = self.codec.decode(msg, scaling=False)
        except FrameCrcError as exc:
            self.e2e_errors += 1
            self._error(str(exc))
            return None
        except FrameError as exc:
            self.frame_errors += 1
            self._error(str(exc))
            return None
        if frame.name == DAQ:
            if not accepted(self.daq_check.check(frame.counter, self.samples)):
                self.e2e_errors += 1
                self._error(f"{DAQ} alive counter {frame.counter}: {self.daq_check.last_status.name}")
            if frame.signals["DaqStep"] != self.samples % self._step_mod:
                self.step_errors += 1
                self._error(f"{DAQ} DaqStep {frame.signals['DaqStep']}, expected {self.samples % self._step_mod}")
            self.saturated += frame.signals["DaqSaturated"]
            self.samples += 1
        elif frame.name == "HIL_ACK":
            self.acks.append(dict(frame.signals))
            if frame.signals["AckedCommand"] == CMD_STOP:
                self.ended = True
        elif frame.name == "HIL_DIAG":
            self.plant_diag = dict(frame.signals)
        return frame.name

    def _control(self, command: int, seed: int = 0) -> None:
        self._send("HIL_CTRL", {"Command": command, "Mode": MODE_LOCKSTEP, "Seed": seed})
        n = len(self.acks)
        deadline = time.monotonic() + self.reply_timeout_s
        while not any(a["AckedCommand"] == command for a in self.acks[n:]):
            if time.monotonic() > deadline:
                raise BenchSessionError(f"no HIL_ACK for command {command} within {self.reply_timeout_s} s")
            self._receive()
        ack = next(a for a in self.acks[n:] if a["AckedCommand"] == command)
        if ack["AckResult"] != 0:
            raise BenchSessionError(f"plant refused HIL_CTRL command {command}")

    def _wait_sample(self, before: int) -> None:
        deadline = time.monotonic() + self.reply_timeout_s
        while self.samples == before:
            if time.monotonic() > deadline:
                raise BenchSessionError(f"no {DAQ} sample {before} within {self.reply_timeout_s} s")
            self._receive()

    def run(self, seed: int, max_samples: int) -> None:
        t0 = time.perf_counter()
        self._control(CMD_RESET, seed)
        # a command ahead of start sets the load for sample 0 too (the plant applies its code
        # and does not step: not started yet)
        self._send("EHA_CMD", {"DigipotCode": self.code, "GateA": 0, "GateB": 0, "EmState": 0, "TickIndex": 0})
        self._control(CMD_START)
        self._wait_sample(0)
        while not self.ended:
            if self.samples >= max_samples:
                raise BenchSessionError(f"bench session: the profile did not end within {max_samples} samples")
            self.tick = (self.tick + 1) & 0xFFFF
            self._send("EHA_CMD", {"DigipotCode": self.code, "GateA": 0, "GateB": 0, "EmState": 0,
                                   "TickIndex": self.tick})
            self._wait_sample(self.samples)
        self.wall_s = time.perf_counter() - t0
        self._control(CMD_STOP)

    def record(self) -> dict:
        sim_s = self.samples * DAQ_PERIOD_S
        return {"mode": "bench", "metrics": {
            "samples": self.samples, "sim_time_s": sim_s, "wall_time_s": self.wall_s,
            "lockstep_realtime_factor": sim_s / self.wall_s if self.wall_s > 0 else 0.0,
            "daq_step_errors": self.step_errors, "daq_saturated": self.saturated, "e2e_errors": self.e2e_errors,
            "daq_counter_errors": self.daq_check.errors, "frame_errors": self.frame_errors,
            "frames_tx": self.transport.stats.tx_frames, "frames_rx": self.transport.stats.rx_frames,
            "link_errors": dict(self.transport.stats.errors), "plant_diag": self.plant_diag,
            "frames_logged": self.log.frames_logged if self.log is not None else 0},
            "last_errors": list(self.last_errors)}


def plant_args(run: BenchRun) -> list[str]:
    args = ["--mode", "bench", "--transport", run.transport, "--port", "0", "--params", run.params,
            "--seed", str(run.seed), "--force-noise-n", repr(run.force_noise_n)]
    if run.segments is not None:
        args += ["--segments", run.segments]
    for e in run.effects:
        args += ["--effect", e]
    return args


def run_bench(run: BenchRun) -> BenchOutcome:
    """Spawn the bench plant, run its whole profile over the wire, write the BLF and record."""
    if not 0 <= run.digipot_code <= 255:
        raise BenchArgumentError(f"digipot_code: 0..255 expected, got {run.digipot_code}")
    out = Path(run.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = load_params(run.params)
    codec = FrameCodec()
    t0 = time.time()
    proc = PlantProcess(plant_args(run))
    try:
        cfg = TransportConfig(kind=run.transport, channel=proc.channel_for(run.transport))
        link = open_transport(cfg)
        log = FrameLog(out / run.log_name)
        try:
            session = BenchSession(link, codec=codec, log=log, digipot_code=run.digipot_code,
                                   reply_timeout_s=run.reply_timeout_s)
            session.run(run.seed, run.max_samples)
        finally:
            link.close()
            log.close()
    finally:
        proc.stop(10.0)
    record = {
        "configuration": {**asdict(run), "transport_config": cfg.to_dict(), "dbc": codec.dbc_path.name,
                          "load_resistance_ohm": params.generator.digipot_resistance_ohm(run.digipot_code)},
        "params_hash": with_effects(params, parse_effects(run.effects)).hash,
        "started_unix_s": t0,
        "bus_load_pct": bus_load(codec, mode="bench").load_pct,
        **session.record(),
        "plant": proc.summary,
        "log": str(log.path),
    }
    record_path = write_session_record(out / "session.json", record)
    return BenchOutcome(record, log.path, record_path, list(proc.lines))
