"""Fault manager: each fault sets its bit and the safe state; recovery rules; the HAL call
pattern of tick(); the tick never raises."""

from array import array

import pytest

from firmware_py import constants as C
from firmware_py import hal as H
from firmware_py.controller import (
    FAULT_ADC_RANGE,
    FAULT_ADC_STALE,
    FAULT_ADC_STUCK,
    FAULT_ESTIMATOR,
    FAULT_INTERNAL,
    FAULT_OVERVOLTAGE,
    FAULT_SPEED_INVALID,
    FAULT_SPEED_STALE,
    POLICY_LQG,
    POLICY_PAPER_RULE,
    Controller,
)

SC_7V = int(round(7.0 / C.ADC_UNIT_PER_COUNT[H.ADC_SUPERCAP_V]))


def rest(k: int) -> list[int]:
    d = (k * 7) % 3 - 1
    return [2048 + d, 2048 - d, 2048 + d, SC_7V, 2048 + d]


def settle(ctl, n=50, speed=2000):
    for k in range(n):
        ctl.step(H.HAL_OK, rest(k), H.HAL_OK, speed)
    assert ctl.fault == 0


def assert_safe(ctl):
    assert not ctl.gate_a and not ctl.gate_b
    assert ctl.digipot_code == C.DIGIPOT_PASSIVE_CODE


def recover_ticks(ctl, bit, speed=2000, start=1000):
    """Good ticks until `bit` clears; returns how many."""
    for n in range(1, 10 * C.FAULT_RECOVER_TICKS):
        ctl.step(H.HAL_OK, rest(start + n), H.HAL_OK, speed)
        if not ctl.fault & bit:
            return n
    raise AssertionError("fault never cleared")


# every channel's band edge that has a count outside it (a band starting at count 0 has no low side)
RANGE_CASES = [(c, s) for c in range(H.ADC_CHANNELS) for s in ("low", "high")
               if not (s == "low" and C.ADC_VALID_MIN[c] == 0)]


@pytest.mark.parametrize("channel,side", RANGE_CASES)
def test_adc_out_of_range(channel, side):
    ctl = Controller()
    settle(ctl)
    counts = rest(0)
    counts[channel] = C.ADC_VALID_MIN[channel] - 1 if side == "low" else C.ADC_VALID_MAX[channel] + 1
    ctl.step(H.HAL_OK, counts, H.HAL_OK, 2000)
    assert ctl.fault & FAULT_ADC_RANGE
    assert_safe(ctl)
    assert recover_ticks(ctl, FAULT_ADC_RANGE) == C.FAULT_RECOVER_TICKS


def test_adc_stuck_only_on_checked_channels():
    ctl = Controller()
    settle(ctl)
    for k in range(C.ADC_STUCK_TICKS[H.ADC_SPRUNG_ACC] + 5):
        c = rest(k)
        c[H.ADC_SPRUNG_ACC] = 2100
        ctl.step(H.HAL_OK, c, H.HAL_OK, 2000)
        if k < C.ADC_STUCK_TICKS[H.ADC_SPRUNG_ACC] - 1:
            assert not ctl.fault & FAULT_ADC_STUCK, k
    assert ctl.fault & FAULT_ADC_STUCK
    assert_safe(ctl)
    assert recover_ticks(ctl, FAULT_ADC_STUCK) == C.FAULT_RECOVER_TICKS
    # the supercap channel (stuck_ticks 0) may sit still for ever
    ctl2 = Controller()
    for k in range(600):
        ctl2.step(H.HAL_OK, rest(k), H.HAL_OK, 2000)
    assert ctl2.fault == 0


def test_adc_stale_tolerated_then_fault_and_error_is_immediate():
    ctl = Controller()
    settle(ctl)
    for _ in range(C.FAULT_STALE_TICKS):
        ctl.step(H.HAL_STALE, rest(0), H.HAL_OK, 2000)
        assert ctl.fault == 0
    ctl.step(H.HAL_STALE, rest(0), H.HAL_OK, 2000)
    assert ctl.fault & FAULT_ADC_STALE
    assert_safe(ctl)
    assert recover_ticks(ctl, FAULT_ADC_STALE) == C.FAULT_RECOVER_TICKS
    ctl.step(H.HAL_ERROR, [0, 0, 0, 0, 0], H.HAL_OK, 2000)
    assert ctl.fault & FAULT_ADC_STALE and not ctl.fault & FAULT_ADC_RANGE   # undefined data is not read


def test_speed_stale_and_invalid():
    ctl = Controller()
    settle(ctl)
    for _ in range(C.FAULT_STALE_TICKS + 1):
        ctl.step(H.HAL_OK, rest(1), H.HAL_STALE, 2000)
    assert ctl.fault & FAULT_SPEED_STALE
    assert_safe(ctl)
    recover_ticks(ctl, FAULT_SPEED_STALE)
    ctl.step(H.HAL_OK, rest(2), H.HAL_OK, C.SPEED_VALID_MAX_COUNT + 1)
    assert ctl.fault & FAULT_SPEED_INVALID
    assert_safe(ctl)
    n = recover_ticks(ctl, FAULT_SPEED_INVALID)
    assert n == C.FAULT_RECOVER_TICKS + 1     # the jump back down is itself one more invalid tick
    ctl.step(H.HAL_OK, rest(3), H.HAL_OK, 2000 + C.SPEED_MAX_STEP_COUNT + 1)
    assert ctl.fault & FAULT_SPEED_INVALID
    # the speed used stays the last valid one
    assert ctl.speed_bin == int((20.0 - C.GT_SPEED0_M_S) / C.GT_SPEED_STEP_M_S + 0.5)


def test_over_voltage_sets_safe_state():
    ctl = Controller()
    settle(ctl)
    c = rest(0)
    c[H.ADC_SUPERCAP_V] = int(round(10.5 / C.ADC_UNIT_PER_COUNT[H.ADC_SUPERCAP_V])) + 1
    ctl.step(H.HAL_OK, c, H.HAL_OK, 2000)
    assert ctl.fault & FAULT_OVERVOLTAGE
    assert_safe(ctl)


def test_estimator_divergence_resets_and_recovers():
    """Accelerometers that read a steady +3 g with the deflection sensor still: no motion of
    the quarter car explains it, the estimate runs off and the fault trips."""
    ctl = Controller()
    settle(ctl)
    tripped = None
    for k in range(3000):
        c = rest(k)
        c[H.ADC_SPRUNG_ACC] = 2048 + int(30.0 / C.ADC_UNIT_PER_COUNT[H.ADC_SPRUNG_ACC]) + (k % 2)
        c[H.ADC_UNSPRUNG_ACC] = 2048 + int(30.0 / C.ADC_UNIT_PER_COUNT[H.ADC_UNSPRUNG_ACC]) + (k % 2)
        ctl.step(H.HAL_OK, c, H.HAL_OK, 2000)
        if ctl.fault & FAULT_ESTIMATOR:
            tripped = k
            break
    assert tripped is not None
    assert_safe(ctl)
    assert max(abs(v) for v in ctl.estimate) == 0.0   # reset to rest
    assert recover_ticks(ctl, FAULT_ESTIMATOR) == C.FAULT_RECOVER_TICKS


class RecordingHal:
    """An in-memory HAL that records the call pattern."""

    def __init__(self, counts, speed, adc_status=H.HAL_OK, raise_on_read=False):
        self.calls: list[str] = []
        self.counts = counts
        self.speed = speed
        self.adc_status = adc_status
        self.raise_on_read = raise_on_read
        self.code = None
        self.gates = None

    def read_adc(self, counts: array) -> int:
        self.calls.append("read_adc")
        if self.raise_on_read:
            raise RuntimeError("driver bug")
        for i, v in enumerate(self.counts):
            counts[i] = v
        return self.adc_status

    def read_speed(self, speed: array) -> int:
        self.calls.append("read_speed")
        speed[0] = self.speed
        return H.HAL_OK

    def write_digipot(self, code: int) -> None:
        self.calls.append("write_digipot")
        self.code = code

    def set_gates(self, gate_a: bool, gate_b: bool) -> None:
        self.calls.append("set_gates")
        self.gates = (gate_a, gate_b)


def test_tick_calls_the_hal_once_in_and_once_out():
    ctl = Controller()
    h = RecordingHal(rest(0), 2000)
    for k in range(5):
        h.counts = rest(k)
        ctl.tick(h)
    assert h.calls == ["read_adc", "read_speed", "write_digipot", "set_gates"] * 5
    assert h.gates == (ctl.gate_a, ctl.gate_b) == (True, False)
    assert h.code == ctl.digipot_code


def test_internal_fault_is_latched_until_reset():
    ctl = Controller()
    h = RecordingHal(rest(0), 2000, raise_on_read=True)
    assert ctl.tick(h) & FAULT_INTERNAL           # no exception out of the tick
    assert h.gates == (False, False) and h.code == C.DIGIPOT_PASSIVE_CODE
    assert ctl.step(H.HAL_OK, ["x", None, 1, 2, 3], H.HAL_OK, 2000) & FAULT_INTERNAL
    for k in range(3 * C.FAULT_RECOVER_TICKS):
        ctl.step(H.HAL_OK, rest(k), H.HAL_OK, 2000)
    assert ctl.fault & FAULT_INTERNAL
    ctl.reset()
    settle(ctl)


def test_policy_is_checked():
    with pytest.raises(ValueError, match="policy"):
        Controller(policy=7)
    assert Controller(POLICY_PAPER_RULE).policy == POLICY_PAPER_RULE != POLICY_LQG
