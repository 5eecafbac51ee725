"""The firmware in closed loop with the scalar plant in one process: an in-memory HAL over
plant_sim.plant.ScalarPlant and the calibration's sensor model (plant_sim.sensors).

Used by the golden-vector export, the firmware bench and the closed-loop tests. Timing per
control period k: the firmware's tick reads the sensors of the plant state at the end of
period k-1 and writes its commands; the plant then advances period k with them (what a
lockstep session over the wire does, without the wire).

Fault injection rewrites what the HAL delivers (counts, statuses, speed) for chosen ticks,
the way a broken sensor or a late frame would; the plant itself is untouched. The drive-mode
input is the vehicle frame as the HAL sees it (`vehicle_frames`: a fresh DriveMode every 100
ticks, the frame's cycle in hil/eha.dbc) or any other `ModeInput`.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from firmware_py import hal as H
from firmware_py.controller import MODE_BALANCED, POLICY_LQG, Controller
from plant_sim.params import ParamSet
from plant_sim.plant import ScalarPlant
from plant_sim.road import Road
from plant_sim.sensors import SensorModel

# An injection gets (tick, counts list, adc status, speed count, speed status) and returns the
# four values the HAL delivers instead.
Injection = Callable[[int, list, int, int, int], tuple[list, int, int, int]]
# The drive-mode input of tick k: (status, DriveMode value).
ModeInput = Callable[[int], tuple[int, int]]
VEHICLE_FRAME_TICKS = 100   # EHA_VEHICLE's cycle (hil/eha.dbc), in ticks


def vehicle_frames(schedule: tuple[tuple[int, int], ...] = ((0, MODE_BALANCED),),
                   every: int = VEHICLE_FRAME_TICKS) -> ModeInput:
    """The vehicle frame as the HAL delivers it: HAL_OK with the DriveMode scheduled at that tick
    on every `every`-th tick (schedule: (from tick, value) pairs, in order), HAL_STALE between."""
    def mode_input(k: int) -> tuple[int, int]:
        if k % every:
            return H.HAL_STALE, 0
        value = schedule[0][1]
        for start, v in schedule:
            if k >= start:
                value = v
        return H.HAL_OK, value
    return mode_input


class PlantHal:
    """The Hal protocol over a ScalarPlant: reads sample plant.outputs through the sensor
    model, writes are held until advance() steps the plant with them."""

    def __init__(self, plant: ScalarPlant, sensors: SensorModel, speed_m_s: float,
                 inject: Injection | None = None, mode_input: ModeInput | None = None) -> None:
        self.plant = plant
        self.sensors = sensors
        self.speed_m_s = float(speed_m_s)
        self.inject = inject
        self.mode_input = mode_input if mode_input is not None else vehicle_frames()
        self.tick_index = 0
        self.code = H.DIGIPOT_CODE_MAX
        self.gate_a = False
        self.gate_b = False
        # what the last read delivered (for the golden vectors)
        self.last_counts = [0] * H.ADC_CHANNELS
        self.last_adc_status = H.HAL_OK
        self.last_speed = 0
        self.last_speed_status = H.HAL_OK
        self.last_mode_status = H.HAL_STALE
        self.last_mode = 0
        gen = plant.params.generator
        self._r_of_code = [gen.digipot_resistance_ohm(c) for c in range(gen.digipot_taps)]

    def read_adc(self, counts: array) -> int:
        c = self.sensors.adc_counts(self.plant.outputs)
        st = H.HAL_OK
        sp = self.sensors.speed_count(self.speed_m_s)
        sst = H.HAL_OK
        if self.inject is not None:
            c, st, sp, sst = self.inject(self.tick_index, c, st, sp, sst)
        # the wire carries uint16 values: what the firmware reads (and the vectors record)
        self.last_counts = [min(max(int(n), 0), 0xFFFF) for n in c]
        self.last_adc_status = st
        self.last_speed = min(max(int(sp), 0), 0xFFFF)
        self.last_speed_status = sst
        for i in range(H.ADC_CHANNELS):
            counts[i] = self.last_counts[i]
        return st

    def read_speed(self, speed: array) -> int:
        speed[0] = self.last_speed
        return self.last_speed_status

    def read_mode(self, mode: array) -> int:
        st, v = self.mode_input(self.tick_index)
        self.last_mode_status = st
        if st == H.HAL_OK:   # between frames the buffer keeps its value
            self.last_mode = min(max(int(v), 0), 0xFF)
        mode[0] = self.last_mode
        return st

    def write_digipot(self, code: int) -> None:
        self.code = int(code)

    def set_gates(self, gate_a: bool, gate_b: bool) -> None:
        if gate_a and gate_b:
            raise AssertionError("firmware asked for both MOSFETs on")  # the interlock's whole point
        self.gate_a = bool(gate_a)
        self.gate_b = bool(gate_b)

    def advance(self):
        out = self.plant.step(self._r_of_code[self.code], self.gate_a, self.gate_b)
        self.tick_index += 1
        return out


@dataclass
class ClosedLoopRecord:
    """Per tick: what the firmware read, what it wrote, and the plant's truth after the step."""
    adc_status: list = field(default_factory=list)
    counts: list = field(default_factory=list)
    speed_status: list = field(default_factory=list)
    speed: list = field(default_factory=list)
    mode_status: list = field(default_factory=list)
    mode_raw: list = field(default_factory=list)
    code: list = field(default_factory=list)
    gate_a: list = field(default_factory=list)
    gate_b: list = field(default_factory=list)
    fault: list = field(default_factory=list)
    em_state: list = field(default_factory=list)
    adc_clipped: list = field(default_factory=list)
    drive_mode: list = field(default_factory=list)
    mode_rejects: list = field(default_factory=list)
    force_cmd_n: list = field(default_factory=list)
    estimate: list = field(default_factory=list)
    sprung_acc_m_s2: list = field(default_factory=list)
    tyre_dynamic_force_n: list = field(default_factory=list)
    regen_power_w: list = field(default_factory=list)
    supercap_voltage_v: list = field(default_factory=list)
    supercap_bank_v: list = field(default_factory=list)
    state: list = field(default_factory=list)

    def array(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name))


def run_closed_loop(params: ParamSet, road: Road, *, ticks: int, policy: int = POLICY_LQG,
                    seed: int = 0, supercap_initial_v: float | None = None,
                    inject: Injection | None = None, controller: Controller | None = None,
                    control_period_s: float = 1e-3, substeps: int = 10,
                    mode_input: ModeInput | None = None) -> ClosedLoopRecord:
    """Run `ticks` control periods of firmware + plant; return the record. `mode_input`: the
    drive-mode input (default: vehicle_frames(), balanced every 100 ticks)."""
    plant = ScalarPlant(params, road, control_period_s=control_period_s, substeps=substeps,
                        supercap_initial_v=supercap_initial_v)
    hal = PlantHal(plant, SensorModel(seed=seed), road.speed_m_s, inject, mode_input)
    ctl = controller if controller is not None else Controller(policy=policy)
    rec = ClosedLoopRecord()
    for _ in range(ticks):
        ctl.tick(hal)
        rec.adc_status.append(hal.last_adc_status)
        rec.counts.append(list(hal.last_counts))
        rec.speed_status.append(hal.last_speed_status)
        rec.speed.append(hal.last_speed)
        rec.mode_status.append(hal.last_mode_status)
        rec.mode_raw.append(hal.last_mode)
        rec.code.append(ctl.digipot_code)
        rec.gate_a.append(ctl.gate_a)
        rec.gate_b.append(ctl.gate_b)
        rec.fault.append(ctl.fault)
        rec.em_state.append(ctl.em_state)
        rec.adc_clipped.append(ctl.adc_clipped)
        rec.drive_mode.append(ctl.drive_mode)
        rec.mode_rejects.append(ctl.mode_rejects)
        rec.force_cmd_n.append(ctl.force_cmd_n)
        rec.estimate.append(list(ctl.estimate))
        rec.state.append(plant.state)
        out = hal.advance()
        rec.sprung_acc_m_s2.append(out.sprung_acc_m_s2)
        rec.tyre_dynamic_force_n.append(out.tyre_dynamic_force_n)
        rec.regen_power_w.append(out.regen_power_w)
        rec.supercap_voltage_v.append(out.supercap_voltage_v)
        rec.supercap_bank_v.append(plant.supercap_bank_v)
    return rec
