"""The controller side of the vibration-table mode: `run_bench(BenchRun(...))` spawns the plant
process in `--mode bench` (hil.controller.spawn), opens the transport, sends a fixed digipot
code every DAQ period, and writes every frame of both directions to a BLF (hil.wire.log) and
the session record, for `eha log2csv` / `eha discrepancy`. The plant side is
hil.plant.bench_mode.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from eha_common.errors import TransportError
from hil.controller.spawn import PlantProcess
from hil.transport import TransportConfig, open_transport
from hil.wire.busload import bus_load
from hil.wire.codec import FrameCodec, FrameCrcError, FrameError
from hil.wire.e2e import AliveCounters, E2EChecker, accepted
from hil.wire.log import FrameLog, write_session_record
from hil.wire.protocol import (
    ACK_DONE,
    CMD_RESET,
    CMD_START,
    CMD_STOP,
    DAQ,
    DAQ_CMD_TIMEOUT_SAMPLES,
    DAQ_PERIOD_S,
    MODE_LOCKSTEP,
    BenchArgumentError,
    parse_effects,
)
from plant_sim.bench import EFFECT_NAMES, split_effects
from plant_sim.params import load_params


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
    plant_fmu: str | None = None  # an FMU as the damper on the table (--plant-fmu, docs/fmi.md)
    fmu_map: str | None = None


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
        self.daq_check = E2EChecker(DAQ, timeout=DAQ_CMD_TIMEOUT_SAMPLES)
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
        if ack["AckResult"] != ACK_DONE:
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
    for flag, value in (("--plant-fmu", run.plant_fmu), ("--fmu-map", run.fmu_map)):
        if value is not None:
            args += [flag, value]
    return args


def run_bench_on(transport_config: TransportConfig, out_dir: str, *, seed: int = 1, digipot_code: int = 128,
                 log_name: str = "frames.blf", reply_timeout_s: float = 5.0,
                 max_samples: int = 200_000) -> BenchOutcome:
    """One bench test over an already running rig (a table whose segment the operator has
    set, or a plant process started separately), reached through `transport_config` (for a
    rig: kind "can" with a python-can interface and channel). Writes the log and the record."""
    if not 0 <= digipot_code <= 255:
        raise BenchArgumentError(f"digipot_code: 0..255 expected, got {digipot_code}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    codec = FrameCodec()
    t0 = time.time()
    link = open_transport(transport_config)
    log = FrameLog(out / log_name)
    try:
        session = BenchSession(link, codec=codec, log=log, digipot_code=digipot_code, reply_timeout_s=reply_timeout_s)
        session.run(seed, max_samples)
    finally:
        link.close()
        log.close()
    record = {"configuration": {"transport_config": transport_config.to_dict(), "dbc": codec.dbc_path.name,
                                "digipot_code": digipot_code, "seed": seed},
              "started_unix_s": t0, "bus_load_pct": bus_load(codec, mode="bench").load_pct,
              **session.record(), "log": str(log.path)}
    record_path = write_session_record(out / "session.json", record)
    return BenchOutcome(record, log.path, record_path, [])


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
        "params_hash": split_effects(params, parse_effects(run.effects, EFFECT_NAMES))[0].hash,
        "started_unix_s": t0,
        "bus_load_pct": bus_load(codec, mode="bench").load_pct,
        **session.record(),
        "plant": proc.summary,
        "log": str(log.path),
    }
    record_path = write_session_record(out / "session.json", record)
    return BenchOutcome(record, log.path, record_path, list(proc.lines))
