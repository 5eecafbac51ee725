"""Fault manager: each fault sets its bit and the safe state; recovery rules; the HAL call
pattern of tick(); the tick never raises."""

import math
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
    assert recover_ticks(ctl, FAULT_SPEED_STALE) == C.FAULT_RECOVER_TICKS
    ctl.step(H.HAL_OK, rest(2), H.HAL_OK, C.SPEED_VALID_MAX_COUNT + 1)
    assert ctl.fault & FAULT_SPEED_INVALID
    assert_safe(ctl)
    n = recover_ticks(ctl, FAULT_SPEED_INVALID)
    assert n == C.FAULT_RECOVER_TICKS + 1     # the jump back down is itself one more invalid tick


def _nearest_bin(speed_m_s: float) -> int:
    return min(range(C.GT_BINS), key=lambda i: abs(C.GT_SPEEDS_M_S[i] - speed_m_s))


def test_a_speed_jump_is_invalid_and_the_last_valid_speed_stays_in_use():
    """Ramp at the largest allowed step to just below the midpoint between two gain-table
    speeds, then jump one count further than allowed: the jump would move the bin, so the bin
    staying put shows the invalid sample was not used."""
    ctl = Controller()
    settle(ctl)
    per = C.SPEED_M_S_PER_COUNT
    mid = 0.5 * (C.GT_SPEEDS_M_S[7] + C.GT_SPEEDS_M_S[8])
    target = int(mid / per) - 1                     # the last count below the midpoint
    raw = 2000
    assert _nearest_bin(target * per) == 7 and _nearest_bin((target + C.SPEED_MAX_STEP_COUNT + 1) * per) == 8
    for k in range(10 * C.FAULT_RECOVER_TICKS):     # bounded: the ramp takes (target - 2000) / step ticks
        if raw == target:
            break
        raw = min(target, raw + C.SPEED_MAX_STEP_COUNT)
        ctl.step(H.HAL_OK, rest(k), H.HAL_OK, raw)
        assert ctl.fault == 0, raw                  # a step of exactly SPEED_MAX_STEP_COUNT is valid
    assert raw == target and ctl.speed_bin == 7
    ctl.step(H.HAL_OK, rest(3), H.HAL_OK, target + C.SPEED_MAX_STEP_COUNT + 1)
    assert ctl.fault & FAULT_SPEED_INVALID
    assert_safe(ctl)
    assert ctl.speed_bin == _nearest_bin(target * per) == 7


def test_over_voltage_sets_safe_state():
    ctl = Controller()
    settle(ctl)
    c = rest(0)
    cut = math.ceil(C.EM_OV_CUT_V / C.ADC_UNIT_PER_COUNT[H.ADC_SUPERCAP_V])  # the first count at or above the cut
    c[H.ADC_SUPERCAP_V] = cut - 1
    ctl.step(H.HAL_OK, c, H.HAL_OK, 2000)
    assert not ctl.fault & FAULT_OVERVOLTAGE
    c[H.ADC_SUPERCAP_V] = cut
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

    def read_mode(self, mode: array) -> int:
        self.calls.append("read_mode")
        return H.HAL_STALE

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
    assert h.calls == ["read_adc", "read_speed", "read_mode", "write_digipot", "set_gates"] * 5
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


def _range_fault_counts(k: int) -> list[int]:
    c = rest(k)
    c[H.ADC_SPRUNG_ACC] = C.ADC_VALID_MAX[H.ADC_SPRUNG_ACC] + 1
    return c


def test_a_fault_that_recurs_during_recovery_starts_its_recovery_again():
    ctl = Controller()
    settle(ctl)
    ctl.step(H.HAL_OK, _range_fault_counts(0), H.HAL_OK, 2000)
    assert ctl.fault & FAULT_ADC_RANGE
    half = C.FAULT_RECOVER_TICKS // 2
    for k in range(half):                      # half way through the recovery ...
        ctl.step(H.HAL_OK, rest(k), H.HAL_OK, 2000)
        assert ctl.fault & FAULT_ADC_RANGE
        assert_safe(ctl)
    ctl.step(H.HAL_OK, _range_fault_counts(1), H.HAL_OK, 2000)  # ... the condition comes back
    assert ctl.fault & FAULT_ADC_RANGE
    # the count starts again: a full FAULT_RECOVER_TICKS from the recurrence, not the half left
    assert recover_ticks(ctl, FAULT_ADC_RANGE) == C.FAULT_RECOVER_TICKS
    assert ctl.fault == 0


def test_two_overlapping_faults_clear_independently():
    """An ADC range fault at tick 0 and a speed-stale fault starting 30 ticks later: each bit
    clears FAULT_RECOVER_TICKS after its own last condition; the safe state holds while either
    is set, and the law's outputs come back only when both are gone."""
    ctl = Controller()
    settle(ctl)
    lag = 30
    stale_from = lag
    stale_until = lag + C.FAULT_STALE_TICKS + 5           # stale speed samples in [stale_from, stale_until)
    stale_cond_last = stale_until - 1                     # the last tick with the speed-stale condition
    history = []
    for k in range(stale_cond_last + C.FAULT_RECOVER_TICKS + 5):
        counts = _range_fault_counts(k) if k == 0 else rest(k)
        speed_status = H.HAL_STALE if stale_from <= k < stale_until else H.HAL_OK
        ctl.step(H.HAL_OK, counts, speed_status, 2000)
        history.append((ctl.fault, ctl.gate_a, ctl.gate_b, ctl.digipot_code))
    range_clear = next(k for k, h in enumerate(history) if not h[0] & FAULT_ADC_RANGE)
    stale_set = next(k for k, h in enumerate(history) if h[0] & FAULT_SPEED_STALE)
    stale_clear = next(k for k in range(stale_set, len(history)) if not history[k][0] & FAULT_SPEED_STALE)
    assert range_clear == C.FAULT_RECOVER_TICKS             # its own count, not restarted by the other fault
    assert stale_set == stale_from + C.FAULT_STALE_TICKS
    assert stale_clear == stale_cond_last + C.FAULT_RECOVER_TICKS
    assert stale_set < range_clear < stale_clear              # they overlapped
    assert history[range_clear][0] == FAULT_SPEED_STALE      # one bit gone, the other still there
    for fault, a, b, code in history[:stale_clear]:
        assert fault and not a and not b and code == C.DIGIPOT_PASSIVE_CODE
    assert all(h[0] == 0 for h in history[stale_clear:]) and history[-1][1]  # MOSFET A back on (charging)


@pytest.mark.parametrize("bank_v,gate", [(7.0, "a"), (9.5, "b")])
def test_after_the_safe_state_the_energy_manager_starts_again_through_its_dead_time(bank_v, gate):
    """docs/firmware.md, Fault manager: the safe state puts the energy manager back to EM_OFF
    with a fresh dead time, and when the fault word clears it restarts through that dead time,
    as at start-up: EM_DEAD_TICKS ticks with both gates off, counting the tick on which the
    word clears, then the side the bank calls for (charge below 9 V, discharge at or above)."""
    sc = int(round(bank_v / C.ADC_UNIT_PER_COUNT[H.ADC_SUPERCAP_V]))

    def counts(k):
        c = rest(k)
        c[H.ADC_SUPERCAP_V] = sc
        return c

    ctl = Controller()
    for k in range(50):
        ctl.step(H.HAL_OK, counts(k), H.HAL_OK, 2000)
    assert ctl.fault == 0 and (ctl.gate_a, ctl.gate_b) == (gate == "a", gate == "b")   # the gate is on
    ctl.step(H.HAL_ERROR, [0, 0, 0, 0, 0], H.HAL_OK, 2000)
    assert ctl.fault & FAULT_ADC_STALE
    assert_safe(ctl)
    gates = []
    for k in range(1, 3 * C.FAULT_RECOVER_TICKS):
        ctl.step(H.HAL_OK, counts(k), H.HAL_OK, 2000)
        if ctl.fault == 0:
            gates.append((ctl.gate_a, ctl.gate_b))
            if len(gates) > C.EM_DEAD_TICKS:
                break
    assert gates[:C.EM_DEAD_TICKS] == [(False, False)] * C.EM_DEAD_TICKS
    assert gates[C.EM_DEAD_TICKS] == (gate == "a", gate == "b")
