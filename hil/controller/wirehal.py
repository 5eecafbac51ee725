"""firmware_py.hal.Hal over the received frames of hil/eha.dbc: the HAL of every controller-side
session (hil.controller.session, hil.controller.realtime) and of the log replay. What it returns
(firmware_py/hal.py statuses):

* ADC: HAL_OK when this tick's EHA_SENSOR_A (the one whose CmdEcho is the counter of the
  command just sent: a late answer to an earlier command is data, but not this tick's)
  arrived and passed E2E and EHA_SENSOR_B (the
  supercap channel) is within its 10-tick schedule; HAL_STALE when EHA_SENSOR_A did not
  arrive this tick (late, lost) or EHA_SENSOR_B is late, the buffer keeping the last values;
  HAL_ERROR when this tick's frame failed E2E (CRC-8, repeated or skipped alive counter),
  or when either frame's data is older than its E2E timeout (3 ticks for A, 30 for B) or the
  link is down.
* speed (EHA_SENSOR_B, 100 Hz): HAL_OK while its last valid frame is within its 10-tick
  schedule (the firmware's 3-tick stale rule is meant for samples that are due each tick),
  HAL_STALE when late, HAL_ERROR past 30 ticks or on an E2E failure of that frame.
* drive mode (EHA_VEHICLE, 10 Hz): HAL_OK on the tick after a valid frame arrived, HAL_STALE
  between frames, HAL_ERROR when that frame failed E2E or none was valid for 300 ticks (three
  cycles) or the link is down. The firmware keeps its mode then and counts (mode_rejects).
  A session given `vehicle_mode` plays the vehicle itself (a bench rig sends no vehicle frame):
  it sends EHA_VEHICLE on its cycle and reads its own frame, as a CAN controller receives what
  it sent; vehicle frames from the peer are then counted and not used.
"""

from __future__ import annotations

from array import array

from firmware_py.hal import (
    ADC_CHANNELS,
    ADC_DEFLECTION,
    ADC_GEN_CURRENT,
    ADC_SPRUNG_ACC,
    ADC_SUPERCAP_V,
    ADC_UNSPRUNG_ACC,
    HAL_ERROR,
    HAL_OK,
    HAL_STALE,
)
from hil.wire.codec import FrameCodec
from hil.wire.e2e import COUNTER_NONE, E2EChecker, accepted

SENSOR_A_TIMEOUT_TICKS = 3
SENSOR_B_TIMEOUT_TICKS = 30
VEHICLE_TIMEOUT_TICKS = 300     # three cycles of EHA_VEHICLE
MAX_DELTA_COUNTER = 2


class WireHal:
    """firmware_py.hal.Hal over the received frames (one instance per session)."""

    def __init__(self, codec: FrameCodec) -> None:
        self.codec = codec
        # one lost frame (already reported as that tick's stale/error) is tolerated by the
        # counter check; two in a row are a WRONG_SEQUENCE error once, then it resynchronises
        self.check_a = E2EChecker("EHA_SENSOR_A", timeout=SENSOR_A_TIMEOUT_TICKS, max_delta_counter=MAX_DELTA_COUNTER)
        self.check_b = E2EChecker("EHA_SENSOR_B", timeout=SENSOR_B_TIMEOUT_TICKS, max_delta_counter=MAX_DELTA_COUNTER)
        self.b_cycle = codec.spec("EHA_SENSOR_B").cycle_time_ms
        self.check_v = E2EChecker("EHA_VEHICLE", timeout=VEHICLE_TIMEOUT_TICKS, max_delta_counter=MAX_DELTA_COUNTER)
        self.drive_mode_raw = 0
        self.v_new = False    # a valid EHA_VEHICLE arrived since the last read_mode
        self.v_error = False  # the last EHA_VEHICLE failed E2E
        self.vehicle_frames = 0
        self.counts = array("H", bytes(2 * ADC_CHANNELS))
        self.speed_raw = 0
        self.plant_step = -1
        self.cmd_echo = COUNTER_NONE
        # counter of the EHA_CMD this step must answer (lockstep); None: any frame is new (real time)
        self.expected_echo: int | None = COUNTER_NONE
        self.late_frames = 0  # valid EHA_SENSOR_A answering an earlier command (after a timeout)
        self.now = 0  # tick index: the checkers' clock
        self.a_new = False  # a valid EHA_SENSOR_A arrived for this tick
        self.a_error = False  # this tick's EHA_SENSOR_A failed E2E
        self.b_error = False
        self.link_down = False
        # outputs of the last tick
        self.digipot_code = 255
        self.gate_a = False
        self.gate_b = False

    # -- frames in (called by the session) -------------------------------------------------
    def sensor_a(self, frame) -> None:
        status = self.check_a.check(frame.counter, self.now)
        if accepted(status):
            s = frame.signals
            c = self.counts
            c[ADC_SPRUNG_ACC] = s["AdcSprungAcc"]
            c[ADC_UNSPRUNG_ACC] = s["AdcUnsprungAcc"]
            c[ADC_DEFLECTION] = s["AdcDeflection"]
            c[ADC_GEN_CURRENT] = s["AdcGenCurrent"]
            self.cmd_echo = s["CmdEcho"]
            if self.expected_echo is None or self.cmd_echo == self.expected_echo:
                self.a_new = True
            else:
                self.late_frames += 1  # newer data than the buffer had, but not this step's
        else:
            self.a_error = True

    def sensor_b(self, frame) -> None:
        status = self.check_b.check(frame.counter, self.now)
        if accepted(status):
            s = frame.signals
            self.counts[ADC_SUPERCAP_V] = s["AdcSupercapV"]
            self.speed_raw = s["VehicleSpeed"]
            self.plant_step = s["PlantStep"]
            self.b_error = False
        else:
            self.b_error = True

    def vehicle(self, frame) -> None:
        status = self.check_v.check(frame.counter, self.now)
        if accepted(status):
            self.drive_mode_raw = frame.signals["DriveMode"]
            self.v_new = True
            self.v_error = False
            self.vehicle_frames += 1
        else:
            self.v_error = True

    def crc_failed(self, name: str) -> None:
        if name == "EHA_SENSOR_A":
            self.check_a.crc_failed(self.now)
            self.a_error = True
        elif name == "EHA_SENSOR_B":
            self.check_b.crc_failed(self.now)
            self.b_error = True
        elif name == "EHA_VEHICLE":
            self.check_v.crc_failed(self.now)
            self.v_error = True

    def next_tick(self) -> None:
        self.now += 1
        self.a_new = False
        self.a_error = False

    # -- the Hal protocol (called by the firmware) ------------------------------------------
    def _b_status(self) -> int:
        chk = self.check_b
        if self.link_down or self.b_error or not chk.fresh(self.now):
            return HAL_ERROR
        return HAL_OK if self.now - chk.last_ok_time <= self.b_cycle else HAL_STALE

    def read_adc(self, counts) -> int:
        if self.link_down or self.a_error or not self.check_a.fresh(self.now):
            return HAL_ERROR
        b = self._b_status()
        if b == HAL_ERROR:
            return HAL_ERROR
        src = self.counts
        for i in range(ADC_CHANNELS):
            counts[i] = src[i]
        return HAL_OK if self.a_new and b == HAL_OK else HAL_STALE

    def read_speed(self, speed) -> int:
        status = self._b_status()
        if status != HAL_ERROR:
            speed[0] = self.speed_raw
        return status

    def read_mode(self, mode) -> int:
        if self.link_down or self.v_error or not self.check_v.fresh(self.now):
            self.v_new = False
            return HAL_ERROR
        mode[0] = self.drive_mode_raw
        if self.v_new:
            self.v_new = False
            return HAL_OK
        return HAL_STALE

    def write_digipot(self, code: int) -> None:
        self.digipot_code = int(code)

    def set_gates(self, gate_a: bool, gate_b: bool) -> None:
        self.gate_a = bool(gate_a)
        self.gate_b = bool(gate_b)
