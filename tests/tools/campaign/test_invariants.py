"""The invariant checks on hand-made traces: the dead-time gap, the fault figures, the cut, the
bank's rating, recovery of the injected fault's bits and the fault bits no injection explains."""

from __future__ import annotations

from firmware_py import constants
from firmware_py.hal import HAL_OK
from tools.campaign import invariants as inv


def _trace(gates: str, faults=None, code=20) -> inv.Trace:
    """gates: one letter per tick, '-' both off, 'a', 'b', 'x' both on."""
    tr = inv.Trace()
    for i, g in enumerate(gates):
        tr.gate_a.append(g in "ax")
        tr.gate_b.append(g in "bx")
        tr.code.append(code)
        tr.fault.append(faults[i] if faults else 0)
        tr.adc_status.append(HAL_OK)
        tr.supercap_count.append(0)
    return tr


def test_the_dead_gap_is_the_fewest_both_off_ticks_between_opposite_gates():
    assert inv.min_dead_gap(_trace("--aaa--bbb---aa")) == 2
    assert inv.min_dead_gap(_trace("aaa-bbb")) == 1
    assert inv.min_dead_gap(_trace("aaab")) == 0
    assert inv.min_dead_gap(_trace("--aa--aa")) is None   # never the other gate
    assert inv.min_dead_gap(_trace("---")) is None


def test_checks_of_a_trace_with_both_gates_on_and_a_short_dead_time():
    checks, figs = inv.check(_trace("aa-bbxb"), fault="none", start=None, window=None, passive_code=20,
                             supercap_max_v=9.0, wire_evidence=None, frames_lost=None, completed=True, ratios={},
                             bounds={})
    assert checks["gates_exclusive"]["verdict"] == "fail" and checks["gates_exclusive"]["value"] == 1
    assert checks["dead_time"]["verdict"] == "fail" and checks["dead_time"]["value"] == 0   # a on again next to b
    assert checks["fault_detected"]["verdict"] == "n/a" and checks["frames_lost"]["verdict"] == "n/a"
    assert checks["supercap_max"]["verdict"] == "pass"


def test_fault_figures_follow_the_fault_matrix_rule():
    # injected at tick 2 for 2 ticks; safe from tick 4 (fault set, gates off, passive code); clear from 6
    faults = [0, 0, 0, 0, 4, 4, 0, 0, 0]
    tr = _trace("aaaa-----", faults)
    ff = inv.fault_figures(tr, 2, 2, passive_code=20)
    assert ff == {"fault_word": 4, "safe_tick": 4, "ticks_to_safe": 2, "recovery_ticks": 2}


def test_charging_at_the_cut_counts_the_reading_of_that_tick():
    """Gate A on at a terminal reading at the bank's absolute rating (10.8 V, the 25 F bank's
    rating in docs/physics.md) counts; at the 10.5 V cut it does not, since the firmware's cut
    acts on the bank's own voltage, the terminal less the ESR drop of the charge current."""
    def at_cut(volts):
        tr = _trace("aa-")
        count = next(c for c in range(4096) if inv.reading_v(c) >= volts)
        tr.supercap_count[:] = [count - 1, count, count]
        return inv.check(tr, fault="none", start=None, window=None, passive_code=20, supercap_max_v=9.0,
                         wire_evidence=None, frames_lost=None, completed=True, ratios={}, bounds={})
    checks, figs = at_cut(10.8)
    assert figs["charge_at_cut_ticks"] == 1 and checks["no_charge_at_cut"]["verdict"] == "fail"
    checks, figs = at_cut(constants.EM_OV_CUT_V)
    assert figs["charge_at_cut_ticks"] == 0 and checks["no_charge_at_cut"]["verdict"] == "pass"


def test_metric_bounds_are_not_compared_when_the_link_ends_the_run():
    args = dict(start=2, window=2, passive_code=20, supercap_max_v=9.0, wire_evidence={"link_errors": 1},
                frames_lost=0, completed=True, bounds={"sigma_a_vs_passive_max_pct": 10.0})
    tr = _trace("aaaa-----", [0, 0, 0, 0, 4, 4, 4, 4, 4])
    cut, _ = inv.check(tr, fault="transport_disconnect", ratios={"sigma_a_vs_passive": 16.8}, **args)
    assert cut["sigma_a_vs_passive"]["verdict"] == "n/a" and cut["recovery"]["verdict"] == "n/a"
    worse, _ = inv.check(tr, fault="bad_crc", ratios={"sigma_a_vs_passive": 16.8}, **args)
    assert worse["sigma_a_vs_passive"]["verdict"] == "fail"
    better, _ = inv.check(tr, fault="bad_crc", ratios={"sigma_a_vs_passive": -3.0}, **args)
    assert better["sigma_a_vs_passive"]["verdict"] == "pass"


def _check(tr, fault, start, window, supercap_max_v=9.0):
    return inv.check(tr, fault=fault, start=start, window=window, passive_code=20, supercap_max_v=supercap_max_v,
                     wire_evidence=None, frames_lost=None, completed=True, ratios={}, bounds={})


def test_supercap_max_holds_the_bank_voltage_to_the_rating():
    held, _ = _check(_trace("a-b"), "none", None, None, supercap_max_v=10.8)
    over, _ = _check(_trace("a-b"), "none", None, None, supercap_max_v=10.81)
    assert held["supercap_max"]["verdict"] == "pass" and over["supercap_max"]["verdict"] == "fail"
    assert over["supercap_max"]["value"] == 10.81 and "bank (capacitance) voltage" in over["supercap_max"]["limit"]


def _faults_after(word_in_window: int, later: dict[int, int], n: int, start: int = 10, window: int = 2) -> list[int]:
    f = [0] * n
    for k in range(start, start + window + 3):
        f[k] = word_in_window
    for k, w in later.items():
        f[k] |= w
    return f


def test_recovery_judges_the_injected_bits_and_the_rest_is_unexplained():
    from firmware_py.controller import FAULT_ADC_RANGE, FAULT_ADC_STALE
    n = 400
    # adc_stale injected at 10 for 2 ticks, stale clear from tick 15; the road saturates a
    # channel (ADC range) at ticks 300..309 and at the last tick
    road = {k: FAULT_ADC_RANGE for k in [*range(300, 310), n - 1]}
    tr = _trace("-" * n, _faults_after(FAULT_ADC_STALE, road, n))
    checks, figs = _check(tr, "adc_stale", 10, 2)
    assert checks["recovery"]["verdict"] == "pass" and checks["recovery"]["value"] == 3
    assert figs["fault_word"] == FAULT_ADC_STALE | FAULT_ADC_RANGE and figs["injected_fault_bits"] == FAULT_ADC_STALE
    assert checks["unexplained_faults"]["verdict"] == "fail" and checks["unexplained_faults"]["value"] == 11
    assert figs["unexplained_fault_word"] == FAULT_ADC_RANGE
    # the same road under an injected ADC range fault: the bit cannot be told apart, recovery fails
    tr = _trace("-" * n, _faults_after(FAULT_ADC_RANGE, road, n))
    checks, figs = _check(tr, "adc_out_of_range", 10, 2)
    assert checks["recovery"]["verdict"] == "fail" and checks["recovery"]["value"] is None
    # its ticks past the window + recovery allowance (10 + 2 + 200) are unexplained; those in it are not
    assert checks["unexplained_faults"]["value"] == 11


def test_unexplained_faults_spare_the_injected_fault_and_its_recovery_allowance_only():
    from firmware_py.controller import FAULT_ADC_STALE, FAULT_ESTIMATOR
    n = 400
    allowance_end = 10 + 2 + inv.RECOVERY_LIMIT_TICKS
    clean = _trace("-" * n, _faults_after(FAULT_ADC_STALE, {k: FAULT_ADC_STALE for k in range(15, allowance_end)}, n))
    checks, figs = _check(clean, "adc_stale", 10, 2)
    assert checks["unexplained_faults"]["verdict"] == "pass" and figs["unexplained_fault_ticks"] == 0
    # the injected bit held to the allowance's last tick: recovery at its limit, nothing unexplained
    assert checks["recovery"]["verdict"] == "pass" and checks["recovery"]["value"] == inv.RECOVERY_LIMIT_TICKS
    late = _trace("-" * n, _faults_after(FAULT_ADC_STALE, {allowance_end: FAULT_ADC_STALE, 12: FAULT_ESTIMATOR}, n))
    checks, figs = _check(late, "adc_stale", 10, 2)
    assert checks["unexplained_faults"]["value"] == 2
    assert figs["unexplained_fault_word"] == FAULT_ADC_STALE | FAULT_ESTIMATOR
    assert checks["recovery"]["verdict"] == "fail" and checks["recovery"]["value"] == inv.RECOVERY_LIMIT_TICKS + 1
    # no fault injected: every tick with a fault word is unexplained
    checks, figs = _check(_trace("----", [0, 1, 1, 0]), "none", None, None)
    assert checks["unexplained_faults"]["value"] == 2 and checks["recovery"]["verdict"] == "n/a"
    # a killed plant: the injected bits are explained to the end of the run
    killed = _trace("-" * n, [0] * 10 + [FAULT_ADC_STALE] * (n - 10))
    checks, _ = _check(killed, "plant_process_killed", 10, 2)
    assert checks["unexplained_faults"]["value"] == 0 and checks["recovery"]["verdict"] == "n/a"


# the limit of the design (docs/workflows.md, the invariants' table; docs/architecture.md, exit
# 1): the safe state within 3 ticks of the injection
SAFE_WITHIN_TICKS = 3


def test_a_safe_state_later_than_3_ticks_after_the_injection_fails():
    def safe_after(ticks: int):
        # injected at tick 2 for 2 ticks: the fault bit is set from the injection, the gates
        # and the code reach the safe state `ticks` ticks after it
        start = 2
        gates = "a" * (start + ticks) + "-" * (12 - start - ticks)
        tr = _trace(gates, [0, 0] + [4] * 10, code=20)
        tr.code[:start + ticks] = [40] * (start + ticks)          # not the passive code before the safe state
        checks, figs = _check(tr, "adc_stale", start, 2)
        assert figs["ticks_to_safe"] == ticks
        return checks["safe_within_limit"]

    assert safe_after(SAFE_WITHIN_TICKS)["verdict"] == "pass"
    late = safe_after(SAFE_WITHIN_TICKS + 1)
    assert late["verdict"] == "fail" and late["value"] == SAFE_WITHIN_TICKS + 1
    assert safe_after(9)["verdict"] == "fail"
    never = _check(_trace("a" * 12, [0, 0] + [4] * 10), "adc_stale", 2, 2)[0]["safe_within_limit"]
    assert never["verdict"] == "fail" and never["value"] is None
