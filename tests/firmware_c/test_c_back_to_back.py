"""Back to back: firmware_py and firmware_c on the same inputs, tick by tick, every output
identical (floats bit for bit). Structured scenarios (b2b_inputs), the closed loop over the
plant, the law alone over any floats, and FAULT_INTERNAL where each build can raise it. The
profile is fixed-seed; EHA_B2B_PROFILE=c-check runs the long one (>= 1e5 ticks)."""

from __future__ import annotations

import math
import struct
from array import array

import b2b_inputs
import pytest
from b2b_inputs import B2B_SETTINGS, PROFILE
from hypothesis import given, settings
from hypothesis import strategies as st

import firmware_c
from firmware_py import constants as C
from firmware_py import hal as H
from firmware_py.controller import FAULT_INTERNAL, Controller

_f32 = struct.Struct("<f")
MAX_TICKS = 1500 if PROFILE == "ci" else 2500


@pytest.fixture(autouse=True)
def _built(c_library):
    return c_library


@settings(B2B_SETTINGS)
@given(b2b_inputs.scenarios(max_ticks=MAX_TICKS))
def test_structured_scenarios_give_identical_outputs_every_tick(sc):
    ticks, bad, first = b2b_inputs.run_both(Controller(policy=sc.policy), firmware_c.Controller(policy=sc.policy),
                                           b2b_inputs.inputs(sc))
    b2b_inputs.STATS["back_to_back_examples"] += 1
    b2b_inputs.STATS["back_to_back_ticks"] += ticks
    b2b_inputs.STATS["back_to_back_mismatched_ticks"] += bad
    assert bad == 0, f"{bad} of {ticks} ticks differ; first {first}"


@pytest.mark.parametrize("name", sorted(b2b_inputs.CURATED))
def test_curated_scenarios_give_identical_outputs_every_tick(name):
    sc = b2b_inputs.CURATED[name]
    ticks, bad, first = b2b_inputs.run_both(Controller(policy=sc.policy), firmware_c.Controller(policy=sc.policy),
                                           b2b_inputs.inputs(sc))
    b2b_inputs.STATS["back_to_back_examples"] += 1
    b2b_inputs.STATS["back_to_back_ticks"] += ticks
    b2b_inputs.STATS["back_to_back_mismatched_ticks"] += bad
    assert bad == 0, f"{name}: {bad} of {ticks} ticks differ; first {first}"


def test_the_curated_scenarios_reach_every_input_fault_recover_and_visit_every_energy_state():
    """The generator is worth its name: every FAULT_* bit but FAULT_INTERNAL is raised by the
    episode of its kind and clears again before the run ends; the energy manager visits all
    of its states."""
    kind_bit = {"adc_range": 0x01, "adc_stuck": 0x02, "adc_frozen": 0x02, "adc_stale": 0x04, "adc_error": 0x04,
                "adc_unknown": 0x04, "speed_stale": 0x08, "speed_error": 0x08, "speed_jump": 0x10,
                "speed_over": 0x10, "overvoltage": 0x20, "estimator": 0x40, "deflection_step": 0x40}
    states = 0
    for name, sc in b2b_inputs.CURATED.items():
        ctl = Controller(policy=sc.policy)
        seen = 0
        for adc_status, counts, speed_status, speed_raw, mode_status, mode_raw, reset in b2b_inputs.inputs(sc):
            if reset:
                ctl.reset()
            seen |= ctl.step(adc_status, array("H", counts), speed_status, speed_raw, mode_status, mode_raw)
            states |= 1 << ctl.em_state
        if name in kind_bit:
            assert seen & kind_bit[name], (name, hex(seen))
            assert ctl.fault == 0, (name, hex(ctl.fault))      # recovered by the end
    assert states == 0b11111


_params = None


@settings(B2B_SETTINGS, max_examples=3 if PROFILE == "ci" else 12)
@given(st.sampled_from("ABCDE"), st.floats(3.0, 42.0), st.sampled_from((0, 1, 2)), st.integers(0, 2 ** 16),
       st.floats(3.0, 10.4), st.integers(400, 1200 if PROFILE == "ci" else 3000))
def test_closed_loop_over_the_plant_is_identical_tick_for_tick(road_class, speed, policy, seed, usc0, ticks):
    """The sensor model turns the plant's physical signals into counts; whatever the C build
    commands goes back into the plant, so any difference would show in every later tick."""
    global _params
    from plant_sim.params import load_params
    from plant_sim.road import iso8608_road
    from tools.firmware.fwsim import run_closed_loop
    if _params is None:
        _params = load_params(C.PARAM_SET_SOURCE)
    road = iso8608_road(road_class, speed, ticks * 1e-3 + 0.01, 1e-3, seed=seed)
    builds = (Controller(policy=policy), firmware_c.Controller(policy=policy))
    recs = [run_closed_loop(_params, road, ticks=ticks, policy=policy, seed=seed, supercap_initial_v=usc0,
                            controller=ctl) for ctl in builds]
    py, c = recs
    names = ("code", "gate_a", "gate_b", "fault", "em_state", "adc_clipped", "force_cmd_n", "estimate")
    bad = [k for k in range(ticks)
           if any(getattr(py, n)[k] != getattr(c, n)[k] for n in names)
           or _f32.pack(py.force_cmd_n[k]) != _f32.pack(c.force_cmd_n[k])
           or array("f", py.estimate[k]).tobytes() != array("f", c.estimate[k]).tobytes()]
    b2b_inputs.STATS["closed_loop_examples"] += 1
    b2b_inputs.STATS["closed_loop_ticks"] += ticks
    b2b_inputs.STATS["closed_loop_mismatched_ticks"] += len(bad)
    assert not bad, f"{len(bad)} ticks differ, first {bad[0]}"
    assert py.counts == c.counts         # the same plant trajectory, so the same sensor frames


_any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-5.0, 5.0),
                       st.floats(-3e4, 3e4), st.sampled_from((0.0, -0.0, 0.02, -0.02, 1e-300, -1e-300)))


@settings(B2B_SETTINGS, max_examples=400 if PROFILE == "ci" else 4000)
@given(st.sampled_from((0, 1, 2)), _any_float, _any_float, _any_float)
def test_the_law_alone_matches_over_any_floats(policy, f_des, v_rel, x2_dot):
    """Steps 5-6 on any double, NaN and infinities included: the same code and commanded
    force, or both raise (Python's int() of a non-finite value; the C's guard)."""
    py, c = Controller(policy=policy), firmware_c.Controller(policy=policy)
    results = []
    for ctl in (py, c):
        try:
            results.append(("code", ctl.law(f_des, v_rel, x2_dot), _f32.pack(ctl.force_cmd_n)))
        except (ValueError, OverflowError, ZeroDivisionError):
            results.append(("raised",))
    assert results[0] == results[1]


def test_law_raises_in_both_builds_where_the_python_int_would_see_a_non_finite_value():
    for policy in (0, 1):
        for ctl in (Controller(policy=policy), firmware_c.Controller(policy=policy)):
            with pytest.raises((ValueError, OverflowError)):
                ctl.law(-1.0, math.inf, math.inf)


class _Hal:
    """A HAL in memory, raising on the read of a given tick."""

    def __init__(self, raise_at: int) -> None:
        self.k = 0
        self.raise_at = raise_at
        self.written = []

    def read_adc(self, counts):
        if self.k == self.raise_at:
            raise OSError("driver fault")
        for i, v in enumerate((2048 + self.k % 3, 2047, 2049 - self.k % 2, 2000, 2048)):
            counts[i] = v
        return H.HAL_OK

    def read_speed(self, speed):
        speed[0] = 2000
        return H.HAL_OK

    def read_mode(self, mode):
        mode[0] = 2
        return H.HAL_OK

    def write_digipot(self, code):
        self.written.append(code)

    def set_gates(self, a, b):
        self.written.append((a, b))
        self.k += 1


def test_tick_through_a_hal_and_an_exception_out_of_it_match():
    """A HAL exception is FAULT_INTERNAL in both (the binding calls eha_internal_fault, the
    C counterpart of the Python top-level catch), latched until reset."""
    hals = [_Hal(raise_at=40), _Hal(raise_at=40)]
    ctls = [Controller(), firmware_c.Controller()]
    for _ in range(300):
        faults = [ctl.tick(h) for ctl, h in zip(ctls, hals)]
        assert faults[0] == faults[1]
        assert b2b_inputs.outputs(ctls[0]) == b2b_inputs.outputs(ctls[1])
    assert ctls[0].fault & FAULT_INTERNAL and hals[0].written == hals[1].written
    for ctl in ctls:
        ctl.reset()
        assert ctl.fault == 0


def test_non_integer_inputs_are_fault_internal_in_both_and_out_of_type_values_are_refused():
    py, c = Controller(), firmware_c.Controller()
    for ctl in (py, c):
        assert ctl.step(H.HAL_OK, ["x", None, 1, 2, 3], H.HAL_OK, 2000) & FAULT_INTERNAL
        assert ctl.digipot_code == C.DIGIPOT_PASSIVE_CODE and not ctl.gate_a and not ctl.gate_b
    assert b2b_inputs.outputs(py) == b2b_inputs.outputs(c)
    with pytest.raises(ValueError, match="uint16"):
        c.step(H.HAL_OK, [2048, 2048, 2048, -1, 2048], H.HAL_OK, 2000)
    with pytest.raises(ValueError, match="uint16"):
        c.step(H.HAL_OK, [2048] * 5, H.HAL_OK, 70000)


def test_the_binding_reads_the_outputs_in_place_and_estimate_is_a_float32_copy():
    c = firmware_c.Controller()
    est = c.estimate
    assert isinstance(est, array) and est.typecode == "f" and len(est) == 5
    c.step(H.HAL_OK, [2100, 2000, 2060, 2000, 2040], H.HAL_OK, 2000)
    assert c.estimate != est            # a copy: the old one did not move
    assert isinstance(c.gate_a, bool) and isinstance(c.digipot_code, int)
