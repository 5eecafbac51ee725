"""A co-simulation master of two FMUs: the firmware FMU (`eha export-fmu firmware`, FMI 3.0)
and a plant FMU (`eha export-fmu plant`, or any plant FMU with its mapping, docs/fmi.md),
stepped in lockstep by us (fmpy runs one FMU; it has no master for several).

Between the two it keeps what the plant process and the wire session keep, in this order, per
control period k (hil.plant.server, hil.controller.session.WireHal):

1. the plant's outputs at step k through our seeded sensor model (plant_sim.sensors.SensorModel:
   the five ADC counts, then the speed count, the noise drawn in that order every step as the
   plant process draws it);
2. the slow channels held for 10 ms: the supercap count and the speed come with EHA_SENSOR_B,
   every 10th step, and are held in between, as the firmware's HAL buffer holds them;
3. the HAL statuses of a healthy lockstep wire: HAL_OK for the ADC and the speed every tick,
   and the vehicle's balanced drive mode, HAL_OK on EHA_VEHICLE's 100 ms cycle and HAL_STALE
   between its frames (the plant process plays the vehicle so in `eha demo`);
4. one doStep of the firmware FMU (one tick) with those inputs;
5. the power stage: both gates on is shoot-through and opens both (the plant process's rule);
   the digipot code becomes R through the parameter set's digipot;
6. one doStep of the plant FMU with R and the gates.

The truth file it writes has the plant process's layout (hil.plant.truth.write_truth_csv), so
the commands (digipot code, gates) and the whole plant response can be compared with a wire
session's, row for row.
"""

from __future__ import annotations

import collections
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from eha_common.errors import InputError
from eha_common.fileio import write_text_atomic
from firmware_py.hal import ADC_CHANNEL_NAMES, ADC_CHANNELS, ADC_SUPERCAP_V, HAL_OK, HAL_STALE
from hil.plant.fmu import FmuPlant, FmuRunError, free_instance, open_plant_fmu
from hil.plant.truth import TRUTH_POS, write_truth_csv
from hil.wire.codec import FrameCodec
from hil.wire.protocol import CONTROL_PERIOD_S, DRIVE_MODES
from plant_sim.params import ParamSet
from plant_sim.road import iso8608_road
from plant_sim.sensors import SensorModel
from tools.fmi.firmware_fmu import INPUTS, OUTPUTS

# the frames' cycles in control periods (hil/eha.dbc, 1 ms each): EHA_SENSOR_B brings the supercap
# channel and the speed, EHA_VEHICLE the vehicle's drive mode
SLOW_EVERY = FrameCodec().spec("EHA_SENSOR_B").cycle_time_ms
VEHICLE_EVERY = FrameCodec().spec("EHA_VEHICLE").cycle_time_ms


class CosimError(InputError):
    """A firmware FMU that cannot be run, or a call of it that failed."""


@dataclass(frozen=True)
class Cosim:
    firmware_fmu: Path
    plant_fmu: Path
    params: ParamSet
    ticks: int
    seed: int = 1
    road: str = "C"
    speed_m_s: float = 20.0
    supercap_initial_v: float | None = None
    policy: int = 0
    fmu_map: Path | None = None


class FirmwareFmu:
    """The firmware FMU through fmpy's FMI 3.0 slave: set the tick's inputs, doStep, read."""

    def __init__(self, path: Path, policy: int) -> None:
        from fmpy import extract
        from fmpy.fmi3 import FMU3Slave
        from fmpy.model_description import read_model_description
        self.path = Path(path)
        self.messages: collections.deque[str] = collections.deque(maxlen=4)
        try:
            md = read_model_description(str(self.path))
        except Exception as exc:
            raise CosimError(f"{self.path}: not a valid FMU: {exc}") from None
        names = {v.name: v for v in md.modelVariables}
        missing = [v.name for v in (*INPUTS, *OUTPUTS) if v.name not in names]
        if md.fmiVersion != "3.0" or missing or md.coSimulation is None:
            raise CosimError(f"{self.path}: expected the firmware FMU of `eha export-fmu firmware` (FMI 3.0 "
                             f"co-simulation); FMI {md.fmiVersion}, missing variables {missing}")
        self._vr = {v.name: names[v.name].valueReference for v in (*INPUTS, *OUTPUTS)}
        self._vr["policy"] = names["policy"].valueReference
        self.unzipdir = extract(str(self.path))
        self.slave = FMU3Slave(guid=md.instantiationToken, unzipDirectory=self.unzipdir,
                               modelIdentifier=md.coSimulation.modelIdentifier, instanceName="firmware")
        self._call("instantiate", lambda: self.slave.instantiate(logMessage=self._log))
        self._call("set policy", self.slave.setInt32, [self._vr["policy"]], [int(policy)])
        self._call("enter initialisation mode", lambda: self.slave.enterInitializationMode(startTime=0.0))
        self._call("exit initialisation mode", self.slave.exitInitializationMode)
        self._in = [self._vr[v.name] for v in INPUTS]
        self._ints = [v.name for v in OUTPUTS if v.type == "Int32"]
        self._bools = [v.name for v in OUTPUTS if v.type == "Boolean"]
        self._int_vrs = [self._vr[n] for n in self._ints]
        self._bool_vrs = [self._vr[n] for n in self._bools]
        self.t = 0.0
        self.k = 0

    def _log(self, env, status, category, message) -> None:
        text = (message or b"").decode("utf-8", "replace")
        self.messages.append(text)
        print(f"eha cosim: {self.path.name}: {text}", file=sys.stderr, flush=True)

    def _call(self, what: str, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:
            said = f"; the FMU said: {' | '.join(self.messages)}" if self.messages else ""
            raise CosimError(f"{self.path}: {what} failed at tick {getattr(self, 'k', 0)}: {exc}{said}") from None

    def tick(self, inputs: dict[str, int]) -> dict:
        """One doStep with the inputs by name (every one of INPUTS); the outputs by name."""
        self._call("set inputs", self.slave.setInt32, self._in, [int(inputs[v.name]) for v in INPUTS])
        self._call("doStep", self.slave.doStep, self.t, CONTROL_PERIOD_S)
        self.k += 1
        self.t = self.k * CONTROL_PERIOD_S
        out = dict(zip(self._ints, self._call("get outputs", self.slave.getInt32, self._int_vrs)))
        out.update(zip(self._bools, self._call("get outputs", self.slave.getBoolean, self._bool_vrs)))
        return out

    def close(self) -> None:
        free_instance(self.slave)
        shutil.rmtree(self.unzipdir, ignore_errors=True)


def run_cosim(c: Cosim) -> dict:
    """The co-simulation of `c`: {"truth": rows (the truth file's), "commands": [(code, a, b)] per
    tick, "faults": the firmware's fault word per tick}."""
    fw = FirmwareFmu(c.firmware_fmu, c.policy)   # the firmware first: a wrong file is refused before the plant
    plant_fmu = open_plant_fmu(c.plant_fmu, c.fmu_map)
    gen = c.params.generator
    r_of_code = tuple(gen.digipot_resistance_ohm(code) for code in range(256))
    code_of_r = {r: code for code, r in reversed(tuple(enumerate(r_of_code)))}
    # the road of the plant process for a session of `ticks` (hil.controller.spawn.plant_args)
    duration = float(f"{c.ticks * CONTROL_PERIOD_S + 1.0:g}")
    road = iso8608_road(c.road, c.speed_m_s, duration, CONTROL_PERIOD_S, c.seed)
    try:
        plant = FmuPlant(plant_fmu, c.params, road, control_period_s=CONTROL_PERIOD_S, code_of_r=code_of_r,
                         supercap_initial_v=c.supercap_initial_v)
    except FmuRunError as exc:
        fw.close()
        raise CosimError(str(exc)) from None
    sensors = SensorModel(seed=c.seed)
    held_code, held_a, held_b = 255, False, False
    slow = (0, 0)
    truth, commands, faults = [], [], []

    def sample(step: int) -> tuple[list[int], int]:
        counts = sensors.adc_counts_of(plant)
        speed = sensors.speed_count(c.speed_m_s)
        values = plant.output_values
        truth.append((step, held_code, int(held_a), int(held_b)) + tuple(values[i] for i in TRUTH_POS)
                     + (plant.supercap_bank_v,))
        return counts, speed

    try:
        for k in range(c.ticks):
            counts, speed = sample(k)
            if k % SLOW_EVERY == 0:
                slow = (counts[ADC_SUPERCAP_V], speed)
            adc = [slow[0] if i == ADC_SUPERCAP_V else counts[i] for i in range(ADC_CHANNELS)]
            # the vehicle frame of a healthy wire: the balanced mode on EHA_VEHICLE's cycle
            mode_status = HAL_OK if k % VEHICLE_EVERY == 0 else HAL_STALE
            out = fw.tick({"adc_status": HAL_OK, "speed_status": HAL_OK, "speed_raw": slow[1],
                           "mode_status": mode_status, "mode_raw": DRIVE_MODES["balanced"],
                           **{f"adc_{name}": adc[i] for i, name in enumerate(ADC_CHANNEL_NAMES)}})
            code, a, b = int(out["digipot_code"]), bool(out["gate_a"]), bool(out["gate_b"])
            commands.append((code, int(a), int(b)))
            faults.append(int(out["fault"]))
            if a and b:   # shoot-through: the power stage opens both (hil.plant.server)
                a = b = False
            held_code, held_a, held_b = code, a, b
            try:
                plant.advance(r_of_code[code], a, b)
            except FmuRunError as exc:
                raise CosimError(str(exc)) from None
        sample(c.ticks)
    finally:
        fw.close()
        plant.close()
    return {"truth": truth, "commands": commands, "faults": faults}


def write_cosim(result: dict, out_dir: Path) -> dict[str, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    truth = out_dir / "plant_truth.csv"
    write_truth_csv(truth, result["truth"])
    commands = out_dir / "commands.csv"
    lines = ["tick,digipot_code,gate_a,gate_b,fault"]
    lines += [f"{k},{c},{a},{b},{f}" for k, ((c, a, b), f) in enumerate(zip(result["commands"], result["faults"]))]
    write_text_atomic(commands, "\n".join(lines) + "\n")
    return {"truth": truth, "commands": commands}


