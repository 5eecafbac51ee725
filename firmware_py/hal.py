"""The hardware abstraction layer: the only door between the firmware and the world.

It stands for the five driver calls of the DSP build (C prototypes in the comments). A
session calls nothing here itself: it hands an object implementing `Hal` to
`Controller.tick(hal)`, which per control period calls, in this order,

    IN   hal.read_adc(counts)    -> status     (once)
         hal.read_speed(speed)   -> status     (once)
         hal.read_mode(mode)     -> status     (once)
    OUT  hal.write_digipot(code)               (once)
         hal.set_gates(gate_a, gate_b)         (once)

and nothing else. Sessions in `hil` implement it over a wire (the plant's sensor frame fills
the ADC and speed buffers; the command frame carries the digipot code and the gate levels);
tests implement it in memory.

Channel order (index into the `counts` buffer; raw 12-bit ADC counts 0..4095 for 0..3.0 V):

    ADC_SPRUNG_ACC    0  sprung-mass accelerometer        x2''      m/s^2  (+ up)
    ADC_UNSPRUNG_ACC  1  unsprung-mass accelerometer      x1''      m/s^2  (+ up)
    ADC_DEFLECTION    2  suspension deflection sensor     x2 - x1   m      (+ extension)
    ADC_SUPERCAP_V    3  supercap bank voltage divider    U_sc      V
    ADC_GEN_CURRENT   4  generator current sensor         I         A      (bipolar Hall sensor)

The vehicle-speed input is not an ADC channel (a wheel-speed / CAN value on the real car): one
unsigned integer in SPEED_UNITS_PER_M_S units (0.01 m/s).

The drive-mode input is the vehicle's selection (a CAN signal on the real car, the vehicle
frame's DriveMode on the wire): one unsigned integer, 0 comfort, 1 balanced, 2 harvest
(firmware_py.controller.MODE_*); any other value names no mode. HAL_OK when a new frame
arrived this tick, HAL_STALE between frames, HAL_ERROR when it failed its E2E check or timed
out. The firmware never faults on it: it keeps the last valid mode and counts.

Status codes (the return value of both reads):

    HAL_OK     0  a fresh sample was taken for this tick
    HAL_STALE  1  no new sample since the previous read; the buffer still holds the previous
                  values (a late frame, a missed conversion)
    HAL_ERROR  2  no valid data at all (bus off, CRC/alive-counter failure, driver error); the
                  buffer content is undefined and must not be used

The scale of each channel (gain, offset, valid range) is not here: it is generated from
plant_sim/data/calibration.toml into firmware_py/constants.py.
"""

from __future__ import annotations

from array import array
from typing import Protocol

# ADC channel order (fixed: the DBC sensor frame, the calibration file and the C header follow it).
ADC_SPRUNG_ACC = 0
ADC_UNSPRUNG_ACC = 1
ADC_DEFLECTION = 2
ADC_SUPERCAP_V = 3
ADC_GEN_CURRENT = 4
ADC_CHANNELS = 5
ADC_CHANNEL_NAMES = ("sprung_acc", "unsprung_acc", "deflection", "supercap_v", "gen_current")

ADC_BITS = 12
ADC_MAX_COUNT = 4095  # (1 << ADC_BITS) - 1
ADC_VREF_V = 3.0

# Vehicle speed input: unsigned integer, 0.01 m/s per unit.
SPEED_UNITS_PER_M_S = 100

# Status of a read.
HAL_OK = 0
HAL_STALE = 1
HAL_ERROR = 2

# Digipot: 8-bit code, 0 = wiper resistance only (most force), 255 = full track (least force).
DIGIPOT_CODE_MIN = 0
DIGIPOT_CODE_MAX = 255


def new_adc_buffer() -> array:
    """The ADC buffer a caller owns (C: uint16_t counts[ADC_CHANNELS])."""
    return array("H", bytes(2 * ADC_CHANNELS))


def new_speed_buffer() -> array:
    """The speed buffer a caller owns (C: uint16_t speed[1])."""
    return array("H", bytes(2))


def new_mode_buffer() -> array:
    """The drive-mode buffer a caller owns (C: uint8_t mode[1])."""
    return array("B", bytes(1))


class Hal(Protocol):
    """What the firmware needs from the hardware, one method per driver call."""

    def read_adc(self, counts: array) -> int:
        """Fill counts[0..ADC_CHANNELS-1] with raw counts (0..ADC_MAX_COUNT) in the channel
        order above; return HAL_OK, HAL_STALE or HAL_ERROR.
        C: int hal_read_adc(uint16_t counts[ADC_CHANNELS]);"""
        ...

    def read_speed(self, speed: array) -> int:
        """Put the vehicle speed (units of 1/SPEED_UNITS_PER_M_S m/s) in speed[0]; return
        HAL_OK, HAL_STALE or HAL_ERROR.
        C: int hal_read_speed(uint16_t *speed);"""
        ...

    def read_mode(self, mode: array) -> int:
        """Put the drive mode the vehicle asks for (0..255; 0..2 name a mode) in mode[0]; return
        HAL_OK (a new frame this tick), HAL_STALE (none since the last read; the buffer keeps
        its value) or HAL_ERROR (failed E2E or timed out: the buffer is undefined).
        C: int hal_read_mode(uint8_t *mode);"""
        ...

    def write_digipot(self, code: int) -> None:
        """Set the digital potentiometer (the generator's external load R) to code
        DIGIPOT_CODE_MIN..DIGIPOT_CODE_MAX.
        C: void hal_write_digipot(uint8_t code);"""
        ...

    def set_gates(self, gate_a: bool, gate_b: bool) -> None:
        """Drive PWM1 (MOSFET A, charge the supercaps) and PWM2 (MOSFET B, discharge into boost
        2). The firmware never asks for both high.
        C: void hal_set_gates(bool gate_a, bool gate_b);"""
        ...
