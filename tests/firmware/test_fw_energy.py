"""Energy manager: MOSFET A/B with the 4 V / 9 V thresholds, interlock, dead time, OV cut.
Also the hypothesis properties of the whole tick over arbitrary supercap and ADC inputs."""

from array import array

from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py import constants as C
from firmware_py.controller import EM_DISCHARGE, FAULT_INTERNAL, FAULT_OVERVOLTAGE, Controller
from firmware_py.hal import ADC_SUPERCAP_V, HAL_ERROR, HAL_OK, HAL_STALE

_F = array("f", [0.0, 0.0])


def fw_volts(count: int) -> float:
    """The supercap voltage exactly as the firmware computes it (float32 constants, float32 store)."""
    _F[0] = C.ADC_ZERO_COUNT[ADC_SUPERCAP_V]
    _F[1] = C.ADC_UNIT_PER_COUNT[ADC_SUPERCAP_V]
    z, g = _F[0], _F[1]
    _F[0] = (count - z) * g
    return _F[0]


def count_for(volts: float) -> int:
    return int(round(volts / C.ADC_UNIT_PER_COUNT[ADC_SUPERCAP_V]))


def rest_counts(k: int, sc_count: int) -> array:
    """A car at rest whose sensors toggle the LSBs (as their noise does), bank at sc_count."""
    d = (k * 7) % 3 - 1
    return array("H", [2048 + d, 2048 - d, 2048 + d, sc_count, 2048])


def run_levels(ctl, counts_seq, speed=2000):
    out = []
    for k, sc in enumerate(counts_seq):
        ctl.step(HAL_OK, rest_counts(k, sc), HAL_OK, speed)
        out.append((ctl.gate_a, ctl.gate_b, ctl.em_state, ctl.fault))
    return out


def test_cycle_4_9_4_with_dead_time_and_debounce():
    ctl = Controller()
    up = [count_for(6.0 + 0.01 * i) for i in range(400)]           # 6 -> 10 V
    down = [count_for(10.0 - 0.01 * i) for i in range(700)]       # 10 -> 3 V
    levels = run_levels(ctl, up + down)
    seq = up + down
    # start-up: EM_DEAD_TICKS with both off, then charge (6 V is inside the band)
    assert all(not a and not b for a, b, _, _ in levels[:C.EM_DEAD_TICKS])
    assert levels[C.EM_DEAD_TICKS][0] and not levels[C.EM_DEAD_TICKS][1]
    a_off = next(i for i in range(C.EM_DEAD_TICKS, len(levels)) if not levels[i][0])
    # A went off after EM_DEBOUNCE_TICKS fresh samples at or above 9 V, not before
    assert all(fw_volts(seq[j]) >= C.EM_DISCHARGE_AT_V for j in range(a_off - C.EM_DEBOUNCE_TICKS + 1, a_off + 1))
    assert fw_volts(seq[a_off - C.EM_DEBOUNCE_TICKS]) < C.EM_DISCHARGE_AT_V
    b_on = next(i for i in range(a_off, len(levels)) if levels[i][1])
    assert b_on - a_off == C.EM_DEAD_TICKS
    b_off = next(i for i in range(b_on, len(levels)) if not levels[i][1])
    assert all(fw_volts(seq[j]) <= C.EM_CHARGE_AT_V for j in range(b_off - C.EM_DEBOUNCE_TICKS + 1, b_off + 1))
    assert fw_volts(seq[b_off - C.EM_DEBOUNCE_TICKS]) > C.EM_CHARGE_AT_V
    a_on = next(i for i in range(b_off, len(levels)) if levels[i][0])
    assert a_on - b_off == C.EM_DEAD_TICKS
    assert not any(a and b for a, b, _, _ in levels)
    assert all(f == 0 for *_, f in levels)


def test_noise_at_a_threshold_switches_once():
    """Hysteresis and debounce: a noisy bank voltage creeping through 9 V switches to discharge
    once and stays there (pure chatter around 9 V never makes 3 samples in a row: no switch)."""
    chatter = run_levels(Controller(), [count_for(8.5)] * 10 + [count_for(9.01 if k % 2 else 8.99) for k in range(300)])
    assert all(a and not b for a, b, _, _ in chatter[C.EM_DEAD_TICKS:])
    ctl = Controller()
    seq = [count_for(8.5)] * 10 + [count_for(8.95 + 0.0005 * k + (0.02 if k % 2 else -0.02)) for k in range(300)]
    levels = run_levels(ctl, seq)
    changes = sum(1 for i in range(1, len(levels)) if levels[i][:2] != levels[i - 1][:2])
    assert changes == 3   # off->A at start-up, A->off, off->B


def first_count_at_or_above(volts: float) -> int:
    """The smallest ADC count the firmware reads as >= volts (its own float32 arithmetic)."""
    c = count_for(volts)
    while fw_volts(c) >= volts:
        c -= 1
    while fw_volts(c) < volts:
        c += 1
    return c


def test_over_voltage_cuts_charging_and_recovers_below_the_recover_level():
    cut = first_count_at_or_above(C.EM_OV_CUT_V)
    recover = first_count_at_or_above(C.EM_OV_RECOVER_V)   # the first count no longer below it
    ctl = Controller()
    run_levels(ctl, [count_for(0.5 * (C.EM_CHARGE_AT_V + C.EM_DISCHARGE_AT_V))] * 10)
    assert ctl.gate_a
    ctl.step(HAL_OK, rest_counts(0, cut - 1), HAL_OK, 2000)
    assert not ctl.fault & FAULT_OVERVOLTAGE and ctl.gate_a      # just below the cut: still charging
    ctl.step(HAL_OK, rest_counts(1, cut), HAL_OK, 2000)
    assert ctl.fault & FAULT_OVERVOLTAGE and not ctl.gate_a and not ctl.gate_b
    assert ctl.digipot_code == C.DIGIPOT_PASSIVE_CODE
    # at the recover level and up to the cut: still held (hysteresis), however long
    run_levels(ctl, [recover, cut - 1] * (3 * C.FAULT_RECOVER_TICKS // 2))
    assert ctl.fault & FAULT_OVERVOLTAGE
    # one count below the recover level: clears after exactly FAULT_RECOVER_TICKS ticks, then
    # dead time, then B (the bank is above EM_DISCHARGE_AT_V)
    assert fw_volts(recover - 1) > C.EM_DISCHARGE_AT_V
    lv = run_levels(ctl, [recover - 1] * (C.FAULT_RECOVER_TICKS + C.EM_DEAD_TICKS + 1))
    first_clear = next(i for i, l in enumerate(lv) if l[3] == 0)
    assert first_clear == C.FAULT_RECOVER_TICKS - 1
    assert lv[-1][1] and not lv[-1][0] and lv[-1][2] == EM_DISCHARGE


adc_counts = st.integers(min_value=0, max_value=4095)
volts = st.floats(min_value=0.0, max_value=11.8, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(volts, adc_counts, adc_counts, adc_counts, adc_counts,
                          st.sampled_from([HAL_OK, HAL_OK, HAL_OK, HAL_STALE, HAL_ERROR]),
                          st.integers(min_value=0, max_value=6000)), min_size=1, max_size=300))
def test_tick_properties_over_arbitrary_inputs(rows):
    ctl = Controller()
    prev = (False, False)
    both_off_run = 10 ** 9
    hist: list[tuple[int, int]] = []   # (fresh supercap count, ok) of fresh samples
    for v, c0, c1, c2, c4, status, speed in rows:
        sc = count_for(v)
        counts = array("H", [c0, c1, c2, sc, c4])
        fault = ctl.step(status, counts, HAL_OK, speed)   # never raises
        assert not fault & FAULT_INTERNAL
        assert 0 <= ctl.digipot_code <= 255
        a, b = ctl.gate_a, ctl.gate_b
        assert not (a and b)
        if fault:
            assert not a and not b and ctl.digipot_code == C.DIGIPOT_PASSIVE_CODE
        if status == HAL_OK:
            hist.append(sc)
        # an on-edge only after the dead time with both off
        if (a and not prev[0]) or (b and not prev[1]):
            assert both_off_run >= C.EM_DEAD_TICKS
        # an off-edge without a fault only at a threshold, debounced
        if not fault and prev[0] and not a:
            assert all(fw_volts(x) >= C.EM_DISCHARGE_AT_V for x in hist[-C.EM_DEBOUNCE_TICKS:])
        if not fault and prev[1] and not b:
            assert all(fw_volts(x) <= C.EM_CHARGE_AT_V for x in hist[-C.EM_DEBOUNCE_TICKS:])
        # charging is never on at or above the cut
        if a:
            assert fw_volts(sc) < C.EM_OV_CUT_V
        both_off_run = both_off_run + 1 if not a and not b else 0
        prev = (a, b)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.integers(-10 ** 6, 10 ** 6), st.integers(-10 ** 6, 10 ** 6),
                          st.integers(-10 ** 6, 10 ** 6), st.integers(-10 ** 6, 10 ** 6),
                          st.integers(-10 ** 6, 10 ** 6), st.integers(-5, 5), st.integers(-5, 5),
                          st.integers(-10 ** 6, 10 ** 6)), min_size=1, max_size=60))
def test_junk_inputs_never_raise_and_never_reach_internal_fault(rows):
    ctl = Controller()
    for c0, c1, c2, c3, c4, s_adc, s_spd, speed in rows:
        fault = ctl.step(s_adc, [c0, c1, c2, c3, c4], s_spd, speed)
        assert not fault & FAULT_INTERNAL
        assert 0 <= ctl.digipot_code <= 255 and not (ctl.gate_a and ctl.gate_b)


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=-3.0, max_value=3.0, allow_nan=False),
       st.floats(min_value=-2e4, max_value=2e4, allow_nan=False),
       st.floats(min_value=-2e4, max_value=2e4, allow_nan=False))
def test_resistance_command_is_monotonic_in_the_desired_force(v, f1, f2):
    """For a fixed relative velocity, more dissipative force asks for a lower R (code);
    with v > 0 the dissipative direction is F < 0, so the code never falls as F rises."""
    ctl = Controller()
    lo, hi = min(f1, f2), max(f1, f2)
    c_lo = ctl.law(lo, v, v)
    c_hi = ctl.law(hi, v, v)
    if v > 0:
        assert c_lo <= c_hi
    elif v < 0:
        assert c_lo >= c_hi
    for f, c in ((lo, c_lo), (hi, c_hi)):
        assert 0 <= c <= 255
        if f * v >= 0:   # not dissipative: the least force
            assert c == C.DIGIPOT_CODE_RMAX


def _check_sequence(rows):
    """The gate properties over one input sequence; returns the number of gate edges seen."""
    ctl = Controller()
    prev = (False, False)
    both_off_run = 10 ** 9
    hist: list[int] = []
    edges = 0
    for sc, d0, d1, d2, status in rows:
        counts = array("H", [2048 + d0, 2048 + d1, 2048 + d2, sc, 2048 + abs(d0)])
        fault = ctl.step(status, counts, HAL_OK, 2000)
        a, b = ctl.gate_a, ctl.gate_b
        assert not fault & FAULT_INTERNAL and 0 <= ctl.digipot_code <= 255
        assert not (a and b)
        if fault:
            assert not a and not b
        if status == HAL_OK:
            hist.append(sc)
        if (a and not prev[0]) or (b and not prev[1]):
            assert both_off_run >= C.EM_DEAD_TICKS
        if not fault and prev[0] and not a:
            assert all(fw_volts(x) >= C.EM_DISCHARGE_AT_V for x in hist[-C.EM_DEBOUNCE_TICKS:])
        if not fault and prev[1] and not b:
            assert all(fw_volts(x) <= C.EM_CHARGE_AT_V for x in hist[-C.EM_DEBOUNCE_TICKS:])
        edges += (a != prev[0]) + (b != prev[1])
        both_off_run = both_off_run + 1 if not a and not b else 0
        prev = (a, b)
    return edges


@st.composite
def bank_walks(draw):
    """A supercap voltage random walk across both thresholds, small sensor motion, mostly
    fresh samples: the inputs under which the energy manager actually switches."""
    n = draw(st.integers(min_value=50, max_value=400))
    v = draw(st.floats(min_value=2.0, max_value=10.0))
    rows = []
    for _ in range(n):
        v = min(max(v + draw(st.floats(min_value=-0.4, max_value=0.4)), 0.0), 11.0)
        rows.append((count_for(v), draw(st.integers(-40, 40)), draw(st.integers(-40, 40)),
                     draw(st.integers(-40, 40)), draw(st.sampled_from([HAL_OK] * 8 + [HAL_STALE]))))
    return rows


@settings(max_examples=60, deadline=None)
@given(bank_walks())
def test_gate_properties_over_supercap_random_walks(rows):
    _check_sequence(rows)


def test_random_walk_property_is_not_vacuous():
    """A fixed walk 3 V -> 10 V -> 3 V under the same checker: the gates do switch."""
    # the sensor channels move a little each tick, as noisy channels do (all of them frozen
    # at once is a hung converter, which the fault manager catches)
    up = [(count_for(3.0 + 0.05 * i), 1 - i % 3, i % 3 - 1, 1 - i % 2, HAL_OK) for i in range(141)]
    down = [(count_for(10.0 - 0.05 * i), i % 3 - 1, 1 - i % 2, 1 - i % 3, HAL_OK) for i in range(141)]
    assert _check_sequence(up + down) >= 4
