"""The vibration-table mode of the plant process: the plant as the paper's bench rig (vibration
table + DAQ, plant_sim.bench.BenchPlant), `python -m hil.plant_server --mode bench ...`
(dispatched here by hil.plant.server). The controller side that drives it and logs the DAQ
frames for `eha log2csv` / `eha discrepancy` is hil.controller.bench_session.


    --transport slcan|socketcand|serial [--port 0] --params NAME|PATH [--seed N]
    [--segments F:A:D[,F:A:D...]] [--effect NAME=VALUE ...] [--force-noise-n SIGMA]
    [--log PATH.blf|.asc] [--accept-timeout S] [--no-slcan-ack] [--plant-fmu FILE.fmu [--fmu-map MAP.toml]]

* `--segments` frequency_hz:amplitude_m:duration_s of each sine segment of the imposed
  displacement (the duration must be a whole number of periods: nothing is rounded behind the
  caller's back); default plant_sim.bench.SWEEP_16S.
* `--effect NAME=VALUE` (repeatable) switches a plant-side effect on: NAME is a field of
  plant_sim.params.EffectsParams (coulomb_friction_n, force_offset_n, ...), validated through
  ParamSet.with_values(effects=...). Unknown names and bad values exit 2 naming them.
* `--force-noise-n` the load cell's noise, N RMS (seeded by --seed; default 0).
* `--plant-fmu FILE.fmu [--fmu-map MAP.toml]`: a co-simulation FMU as the damper on the table
  (coupling bench_damper, hil.plant.fmu.FmuBenchPlant, docs/fmi.md): it takes the table's
  motion and the load, returns the load cell's force and the current; the noise, the DAQ
  ranges and the frames stay. A failing FMU call stops the run cleanly (reason
  "plant_fmu_error", exit 2).

Stepping: the lockstep contract of the road mode (HIL_CTRL Mode 0): reset / start / stop are
answered with HIL_ACK; start sends the DAQ sample of t = 0; each EHA_CMD is one DAQ period:
its digipot code sets the generator load (generator.digipot_resistance_ohm) and the plant
answers with the next EHA_DAQ sample (and HIL_DIAG every 100th sample). An EHA_CMD that fails
the E2E check (or has the wrong DLC) still counts as the period, but the load is held. After the last sample of the
profile the plant sends an unsolicited HIL_ACK(stop) (as the road mode at --duration; just
ahead of that sample, in the same batch) and waits for the stop frame; commands after the end
are counted (`commands_after_end`), not answered.
No EHA_SENSOR_A/B frames are sent in this mode (hil.wire.busload mode "bench").

A DAQ value outside its DBC range is sent at the range limit with DaqSaturated = 1 and counted
(`daq_saturated` in the STOPPED summary): a saturated sensor, flagged, never silent.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from typing import Sequence

import can
import numpy as np

from eha_common.errors import InputError
from hil.plant.fmu import FmuBenchPlant, FmuRunError, PlantFmu, add_fmu_arguments, fmu_from_args
from hil.plant.link import (
    LinkListener,
    OneLineParser,
    add_link_arguments,
    check_link_arguments,
    open_link,
    out,
    serve,
    startup_failed,
    stop_server_on_signals,
)
from hil.transport import StreamEndpoint, TransportClosedError
from hil.wire.codec import DBC_PATH, FrameCodec, FrameCrcError, FrameError, SignalRangeError
from hil.wire.e2e import AliveCounters, E2EChecker, accepted
from hil.wire.log import FrameLog, log_format_of
from hil.wire.protocol import (
    ACK_DONE,
    ACK_REFUSED,
    CMD_RESET,
    CMD_START,
    CMD_STOP,
    DAQ,
    DAQ_CMD_TIMEOUT_SAMPLES,
    DAQ_PERIOD_S,
    DAQ_SIGNALS,
    MODE_LOCKSTEP,
    BenchArgumentError,
    SegmentSpec,
    parse_effects,
    parse_segments,
)
from plant_sim.bench import (
    EFFECT_NAMES,
    NO_BENCH_EFFECTS,
    SWEEP_16S,
    BenchPlant,
    SineSegment,
    check_segments,
    split_effects,
)
from plant_sim.effects import BenchEffects
from plant_sim.params import ParamSet, load_params

POLL_S = 0.05


# -- plant side ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class BenchConfig:
    params: ParamSet
    segments: tuple[SineSegment, ...] = SWEEP_16S
    seed: int = 0
    force_noise_n: float = 0.0
    bench: BenchEffects = NO_BENCH_EFFECTS
    fmu: PlantFmu | None = None   # an FMU as the damper (hil.plant.fmu) instead of BenchPlant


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
        self.xcp_frames = 0  # XCP on CAN frames seen on the bus (passed by, not link errors)
        self.last_e2e_errors: list[str] = []
        self.resistances: set[float] = set()
        self.fmu_error: str | None = None
        self.plant = None
        gen = config.params.generator
        self._code_of_r: dict[float, int] = {}
        for code in range(256):
            self._code_of_r.setdefault(gen.digipot_resistance_ohm(code), code)
        self._reset(config.seed)

    def _reset(self, seed: int) -> None:
        self.seed = seed
        gen = self.cfg.params.generator
        self.held_code = 255
        if self.cfg.fmu is not None:
            if self.plant is not None:
                self.plant.close()
            self.plant = FmuBenchPlant(self.cfg.fmu, self.cfg.params, self.cfg.segments, sample_period_s=DAQ_PERIOD_S,
                                       load_resistance_ohm=gen.digipot_resistance_ohm(self.held_code),
                                       code_of_r=self._code_of_r)
        else:
            self.plant = BenchPlant(self.cfg.params, self.cfg.segments, sample_period_s=DAQ_PERIOD_S,
                                    load_resistance_ohm=gen.digipot_resistance_ohm(self.held_code),
                                    bench=self.cfg.bench)
        self.rng = np.random.default_rng(seed)
        self.samples_sent = 0
        self.started = False
        self.finished = False
        self.last_tick: int | None = None
        self.cmd_checker = E2EChecker("EHA_CMD", timeout=DAQ_CMD_TIMEOUT_SAMPLES, max_delta_counter=2)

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
        try:
            smp = self.plant.step()
        except FmuRunError as exc:   # a failing FMU stops the run cleanly, what is logged stays
            self.fmu_error = str(exc)
            self.finished = True
            self._ack(CMD_STOP, ACK_DONE)
            self.stop_reason = "plant_fmu_error"
            return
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
            self._ack(CMD_STOP, ACK_DONE)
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
                if self.codec.is_xcp(msg):
                    self.xcp_frames += 1  # XCP on CAN between the controller and a master: not the plant's
                else:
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
            self._ack(cmd, ACK_REFUSED)
        elif cmd == CMD_RESET:
            self._reset(s["Seed"])
            self._ack(cmd, ACK_DONE)
        elif cmd == CMD_START:
            self._ack(cmd, ACK_DONE)
            if not self.started:
                self.started = True
                self.resistances.add(self.plant.load_resistance_ohm)
                with self.ep.batch():
                    self._send_sample()
        elif cmd == CMD_STOP:
            self._ack(cmd, ACK_DONE)
            self.stop_reason = "stop_frame"
        else:
            self._ack(cmd, ACK_REFUSED)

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
                "daq_saturated": self.daq_saturated, "xcp_frames": self.xcp_frames,
                "load_resistances_ohm": sorted(self.resistances),
                "effects": {k: v for k, v in {**asdict(self.cfg.params.effects),
                                              **asdict(self.cfg.bench)}.items() if v},
                "segments": [asdict(s) for s in self.cfg.segments], "last_errors": list(st.last_errors),
                "last_e2e_errors": list(self.last_e2e_errors)}


def _nonneg(text: str) -> float:
    v = float(text)
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog="python -m hil.plant_server --mode bench",
                                 description="Simulated force-characteristic bench test behind the HIL wire.")
    ap.add_argument("--mode", choices=("bench",), required=True)
    add_link_arguments(ap)
    ap.add_argument("--seed", type=int, default=0, help="load-cell noise seed")
    ap.add_argument("--segments", default=None, metavar="F:A:D[,F:A:D...]",
                    help="sine segments frequency_hz:amplitude_m:duration_s (default: the 16 s sweep)")
    ap.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE",
                    help="plant-side effect size (repeatable): "
                         f"{', '.join(EFFECT_NAMES)}")
    ap.add_argument("--force-noise-n", type=_nonneg, default=0.0, help="load-cell noise, N RMS")
    add_fmu_arguments(ap)
    return ap


def sine_segments(specs: tuple[SegmentSpec, ...], text: str) -> tuple[SineSegment, ...]:
    """The wire's `--segments` as the table's motion, checked against the table's limits."""
    segments = tuple(SineSegment(s.frequency_hz, s.amplitude_m, s.cycles) for s in specs)
    try:
        check_segments(segments)
    except InputError as exc:
        raise BenchArgumentError(f"--segments {text!r}: {exc}") from None
    return segments


def bench_effects(params: ParamSet, effects: dict[str, float]) -> tuple[ParamSet, BenchEffects]:
    """The `--effect` sizes as physics: the plant's in the parameter set, the force test's own."""
    try:
        return split_effects(params, effects)
    except InputError as exc:
        raise BenchArgumentError(f"--effect: {exc}") from None


def plant_main(argv: list[str]) -> int:
    """`python -m hil.plant_server --mode bench ...` (same stdout protocol and exit codes)."""
    args = build_parser().parse_args(argv)
    try:
        check_link_arguments(args)
        segments = sine_segments(parse_segments(args.segments), args.segments) if args.segments is not None \
            else SWEEP_16S
        params, bench = bench_effects(load_params(args.params), parse_effects(args.effect, EFFECT_NAMES))
        if args.plant_fmu is not None and args.effect:
            raise BenchArgumentError("--effect: not with --plant-fmu (the FMU is the damper, effects and all)")
        fmu = fmu_from_args(args, "bench")
        server = BenchServer(BenchConfig(params, segments, args.seed, args.force_noise_n, bench, fmu),
                             codec=FrameCodec(args.dbc or DBC_PATH, xcp_can_ids=args.xcp_can_ids))
        if args.log:
            log_format_of(args.log)
    except FmuRunError as exc:
        return startup_failed(InputError(str(exc)))
    except InputError as exc:
        return startup_failed(exc)
    try:
        link = LinkListener(args.port)
    except OSError as exc:
        return startup_failed(exc, args.port)
    stopped_by = stop_server_on_signals(server)
    stream = link.accept(args.accept_timeout, keep_listening=args.max_clients > 1)
    if stream is None:
        return 1
    summary = serve(server, open_link(args.transport, link, stream, args), args.log)
    if fmu is not None:
        summary["plant_fmu"] = fmu.describe()
        summary["plant_fmu_error"] = server.fmu_error
        server.plant.close()
        fmu.close()
    out("STOPPED " + json.dumps(summary))
    if server.fmu_error is not None:
        print(f"plant_server: {server.fmu_error}", file=sys.stderr, flush=True)
        return 2
    # a run ended by a signal exits as the shell expects (128 + N) once its log and summary are out
    return 128 + stopped_by[0] if stopped_by else 0


def wants_bench(argv: Sequence[str]) -> bool:
    """Whether a plant_server command line asks for the bench mode (`--mode bench`)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--mode")
    known, _ = pre.parse_known_args(list(argv))
    return known.mode == "bench"


