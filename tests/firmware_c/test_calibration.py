"""The calibration structure in both builds (firmware_py.calibration, C eha_cal_t): one layout,
one reference page, the same refusals, and the same ticks on a working page."""

from __future__ import annotations

import ctypes
import math
import struct
from pathlib import Path

import pytest

from firmware_py import constants as g
from firmware_py.calibration import TICKS_MAX, Calibration, check, f32, reference
from firmware_py.controller import EM_CHARGE, POLICY_LQG, POLICY_PASSIVE, Controller
from firmware_py.hal import ADC_MAX_COUNT
from tools.firmware.export import VECTOR_COLUMNS, read_vectors

GOLDEN = Path(__file__).resolve().parents[1] / "firmware" / "golden"


@pytest.fixture
def c_controller(c_library):
    import firmware_c

    return firmware_c.Controller


def test_the_c_structure_has_the_python_layout_and_the_same_reference_page(c_controller):
    ref = reference(g)
    c = c_controller()
    assert c.library.cal_size == ref.size
    assert list(c.library.cal_offsets) == [ref.offset[name] for name, _code, _n in ref.layout]
    assert c.calibration_bytes() == Controller().calibration_bytes() == ref.to_bytes()
    # the reference page holds the generated constants, float32 as stored
    assert ref.em_discharge_at_v == f32(g.EM_DISCHARGE_AT_V)
    assert list(ref.gt_mode_k) == [f32(v) for v in g.GT_MODE_K]
    assert list(ref.adc_valid_min) == list(g.ADC_VALID_MIN)
    # a page survives its byte image
    back = Calibration(ref.bins, ref.subsets, ref.modes)
    back.load(ref.to_bytes())
    assert back.to_bytes() == ref.to_bytes()


def _nan(name, i=0):
    def fn(cal):
        v = getattr(cal, name)
        if isinstance(v, float):
            setattr(cal, name, math.nan)
        else:
            v[i] = math.nan
    return fn


def _set(name, value, i=None):
    def fn(cal):
        if i is None:
            setattr(cal, name, value)
        else:
            getattr(cal, name)[i] = value
    return fn


# (what, the change, accepted?) - every rule of firmware_py.calibration.check / eha_set_cal, each
# broken alone, and its boundary that is still accepted
CASES = [
    ("reference", lambda cal: None, True),
    ("NaN charge threshold", _nan("em_charge_at_v"), False),
    ("+inf residual bound", _set("est_max_residual_m", math.inf), False),
    ("-inf guard", _set("v_guard_m_s", -math.inf), False),
    ("NaN state bound", _nan("est_limits", 4), False),
    ("NaN ADC zero", _nan("adc_zero_count", 2), False),
    ("NaN ADC gain", _nan("adc_unit_per_count", 1), False),
    ("NaN mode gain", _nan("gt_mode_k", 3 * 16 * 5 - 1), False),
    ("NaN Bd", _nan("gt_bd", 7), False),
    ("inf Ad", _set("gt_ad", math.inf, 11), False),
    ("NaN NF", _nan("gt_nf", 100), False),
    ("NaN M", _nan("gt_m", 2000), False),
    ("NaN L", _nan("gt_l", 1919), False),
    ("charge at discharge", _set("em_charge_at_v", f32(g.EM_DISCHARGE_AT_V)), False),
    ("discharge at the cut", _set("em_discharge_at_v", f32(g.EM_OV_CUT_V)), False),
    ("cut above the rating", _set("em_ov_cut_v", f32(g.EM_OV_HARD_V + 0.1)), False),
    ("cut at the rating", _set("em_ov_cut_v", f32(g.EM_OV_HARD_V)), True),
    ("recover at the cut", _set("em_ov_recover_v", f32(g.EM_OV_CUT_V)), False),
    ("no dead time", _set("em_dead_ticks", 0), False),
    ("dead time at the maximum", _set("em_dead_ticks", TICKS_MAX), True),
    ("dead time above the maximum", _set("em_dead_ticks", TICKS_MAX + 1), False),
    ("negative debounce", _set("em_debounce_ticks", -1), False),
    ("no debounce", _set("em_debounce_ticks", 0), True),
    ("negative stale limit", _set("fault_stale_ticks", -1), False),
    ("negative recovery", _set("fault_recover_ticks", -1), False),
    ("no residual count", _set("est_residual_ticks", 0), False),
    ("zero guard", _set("v_guard_m_s", 0.0), False),
    ("zero residual bound", _set("est_max_residual_m", 0.0), False),
    ("passive code 255", _set("digipot_passive_code", 255), True),
    ("valid band below 0", _set("adc_valid_min", -1, 0), False),
    ("empty valid band", _set("adc_valid_min", 3890, 1), False),
    ("valid band above full scale", _set("adc_valid_max", ADC_MAX_COUNT + 1, 2), False),
    ("valid band to full scale", _set("adc_valid_max", ADC_MAX_COUNT, 2), True),
    ("low clip below -1", _set("adc_clip_min", -2, 3), False),
    ("low clip above full scale", _set("adc_clip_min", ADC_MAX_COUNT + 1, 0), False),
    ("high clip below 0", _set("adc_clip_max", -1, 4), False),
    ("high clip above full scale", _set("adc_clip_max", ADC_MAX_COUNT + 1, 1), False),
    ("negative stuck limit", _set("adc_stuck_ticks", -1, 0), False),
    ("stuck limit above the maximum", _set("adc_stuck_ticks", TICKS_MAX + 1, 4), False),
]


@pytest.mark.parametrize("what,change,accepted", CASES, ids=[c[0] for c in CASES])
def test_both_builds_accept_and_refuse_the_same_sets(c_controller, what, change, accepted):
    page = reference(g).copy()
    change(page)
    assert (check(page) == 0) is accepted
    for ctl in (Controller(), c_controller()):
        before = ctl.calibration_bytes()
        code = ctl.set_calibration(page.to_bytes())
        assert code == (0 if accepted else -1), (what, type(ctl))
        assert ctl.calibration_bytes() == (page.to_bytes() if accepted else before)


def test_a_null_page_is_refused_by_the_c_build(c_controller):
    ctl = c_controller()
    assert ctl._lib.eha_set_cal(ctl._c, None) == -1
    assert ctl.calibration_bytes() == reference(g).to_bytes()


def test_a_page_of_another_size_is_refused(c_controller):
    for ctl in (Controller(), c_controller()):
        assert ctl.set_calibration(reference(g).to_bytes()[:-4]) == -1


def _tuned_page() -> Calibration:
    """A working page unlike the reference in each kind of value: thresholds, ticks, the passive
    code, an ADC gain and every regulator gain."""
    page = reference(g).copy()
    page.em_discharge_at_v = f32(8.5)
    page.em_debounce_ticks = 5
    page.em_dead_ticks = 4
    page.digipot_passive_code = 60
    page.adc_unit_per_count[0] = f32(page.adc_unit_per_count[0] * 1.01)
    for i in range(len(page.gt_mode_k)):
        page.gt_mode_k[i] = f32(page.gt_mode_k[i] * 0.9)
    return page


def _outputs(ctl) -> tuple:
    return (ctl.digipot_code, ctl.gate_a, ctl.gate_b, ctl.fault, ctl.em_state, ctl.speed_bin,
            struct.pack("<f", ctl.force_cmd_n), ctl.estimate.tobytes())


@pytest.mark.parametrize("vectors,policy", [("c_road_20ms_lqg.csv", POLICY_LQG),
                                            ("supercap_cycle.csv", POLICY_LQG),
                                            ("c_road_20ms_passive.csv", POLICY_PASSIVE)])
def test_the_builds_tick_bit_identically_on_a_working_page(c_controller, vectors, policy):
    """The golden vectors' inputs through both builds, switched to a tuned working page a third
    of the way in and back to the reference at two thirds: the outputs are the same tick for
    tick, and they differ from the reference run where the page is in use."""
    _meta, rows = read_vectors(GOLDEN / "vectors" / vectors)
    col = {n: i for i, n in enumerate(VECTOR_COLUMNS)}
    page = _tuned_page().to_bytes()
    py, c, ref = Controller(policy), c_controller(policy), Controller(policy)
    n = len(rows)
    differs = 0
    for k, r in enumerate(rows):
        if k == n // 3:
            assert py.set_calibration(page) == 0 and c.set_calibration(page) == 0
        if k == 2 * n // 3:
            assert py.set_calibration(None) == 0 and c.set_calibration(None) == 0
        args = (r[col["adc_status"]], [r[col[f"adc_{ch}"]] for ch in ("sprung_acc", "unsprung_acc", "deflection",
                                                                        "supercap_v", "gen_current")],
                r[col["speed_status"]], r[col["speed_raw"]], r[col["mode_status"]], r[col["mode_raw"]])
        for ctl in (py, c, ref):
            ctl.step(*args)
        assert _outputs(py) == _outputs(c), (vectors, k)
        if n // 3 <= k < 2 * n // 3 and _outputs(py) != _outputs(ref):
            differs += 1
    assert differs > 0
    if policy == POLICY_PASSIVE:   # the passive damper holds the page's passive code
        assert py.set_calibration(page) == 0 and c.set_calibration(page) == 0
        py.step(*args)
        c.step(*args)
        assert py.digipot_code == c.digipot_code == 60


def test_a_new_set_takes_effect_at_the_next_tick_not_before(c_controller):
    """The energy manager at 8.7 V charges under the reference page (9 V); a page with 8.5 V
    set between two ticks is what the next tick compares with."""
    for ctl in (Controller(), c_controller()):
        sc = round(8.7 / g.ADC_UNIT_PER_COUNT[3] + g.ADC_ZERO_COUNT[3])
        counts = [2047, 2047, 2047, sc, 2047]
        for k in range(20):
            counts[0] = counts[1] = counts[2] = 2040 + k % 13
            ctl.step(0, counts, 0, 2000)
        assert ctl.em_state == EM_CHARGE and ctl.gate_a
        page = reference(g).copy()
        page.em_discharge_at_v = f32(8.5)
        page.em_debounce_ticks = 1
        assert ctl.em_state == EM_CHARGE                      # nothing moves on the set alone
        assert ctl.set_calibration(page) == 0
        assert ctl.em_state == EM_CHARGE and ctl.gate_a
        counts[0] = 2000
        ctl.step(0, counts, 0, 2000)
        assert not ctl.gate_a and not ctl.gate_b               # debounce 1: this tick already both off


def test_ctypes_binding_keeps_the_page_in_use_when_a_set_is_refused(c_controller):
    ctl = c_controller()
    good = _tuned_page()
    assert ctl.set_calibration(good) == 0
    in_use = ctl._page_in_use
    bad = good.copy()
    bad.em_dead_ticks = 0
    assert ctl.set_calibration(bad) == -1
    assert ctl._page_in_use == in_use and ctl.calibration_bytes() == good.to_bytes()
    assert ctypes.sizeof(ctl._pages[0]) == reference(g).size


def test_a_page_without_stuck_checks_judges_no_channel_frozen(c_controller):
    """With no channel noise-checked (every stuck_ticks 0), a converter repeating every count
    is not a hung converter: there is no channel whose noise should have moved. Under the
    reference page the same input is FAULT_ADC_STUCK after FAULT_STALE_TICKS samples."""
    from firmware_py.controller import FAULT_ADC_STUCK

    page = reference(g).copy()
    for i in range(len(page.adc_stuck_ticks)):
        page.adc_stuck_ticks[i] = 0
    counts = [2047, 2047, 2047, 2300, 2047]
    runs = {}
    for name, cal in (("reference", None), ("no stuck checks", page)):
        ctls = (Controller(), c_controller())
        for ctl in ctls:
            assert ctl.set_calibration(cal) == 0
        faults = []
        for _ in range(g.FAULT_STALE_TICKS + 5):
            out = [ctl.step(0, counts, 0, 2000) for ctl in ctls]
            assert out[0] == out[1]
            faults.append(out[0])
        runs[name] = faults
    assert runs["reference"][-1] & FAULT_ADC_STUCK
    assert not any(f & FAULT_ADC_STUCK for f in runs["no stuck checks"])
