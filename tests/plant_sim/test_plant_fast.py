"""The scalar plant's fast path against its general (reference) path, bit for bit.

ScalarPlant(fast=True) (the default without backlash, oil column or sensor delay) writes the
shared laws (quarter_car.rk4_step, eha.rod_force / generator_current, storage.storage_step)
out in one function; ScalarPlant(fast=False) runs the laws as written. Both must give the
same doubles, not merely close ones: a seeded HIL run must keep its bits whichever path runs.
Likewise SensorModel.adc_counts_of(plant) against adc_counts(plant.outputs), and the sensor
model's block-drawn noise against one generator call per sample.
"""

import dataclasses
import itertools
import math
import struct

import numpy as np
import pytest

from plant_sim.eha import PlantCoefficients, SimulationDiverged, max_stable_step_s
from plant_sim.params import load_params
from plant_sim.plant import OUTPUT_FIELDS, PlantInputError, PlantOutputs, ScalarPlant, output_index, outputs_from_values
from plant_sim.road import bump_road, iso8608_road, sine_road
from plant_sim.sensors import NOISE_BLOCK, CalibrationError, SensorModel, calibration_from_dict, load_calibration
from plant_sim.storage import ScalarStorage, StorageCoefficients, storage_step
from tools.perf.plant import plant_us_per_period

PERIODS = 3000
SHIPPED = ("paper_table1", "before", "calibrated", "calibrated_before")
GATES = list(itertools.product((False, True), repeat=2))


def _bits(values):
    """Floats as their 8 bytes (so -0.0 != 0.0 and NaN payloads count), the rest as is."""
    return tuple(struct.pack("<d", x) if isinstance(x, float) else (type(x), x) for x in values)


def _gates(k, pattern):
    """Mostly charging ("up": A on) or mostly discharging ("down": B on), every 16 periods
    also the other three combinations, so all four occur throughout the run."""
    m = k % 16
    main = m < 11
    if pattern == "up":
        return main or m == 13, m in (12, 13)
    return m in (12, 13), main or m == 13


def _min_substeps(p, wanted):
    h_max = max_stable_step_s(PlantCoefficients.from_params(p))
    return max(wanted, math.ceil(1e-3 / h_max))


def _run_both(p, road, substeps, pattern, vc0, periods=PERIODS):
    """Both paths side by side with R sweeping 0..R_max (both ends exactly) and the gates of
    `pattern`; asserts identical output_values every period, identical PlantOutputs and
    identical sensor counts (adc_counts_of vs adc_counts). Returns the bank voltages seen."""
    fast = ScalarPlant(p, road, substeps=substeps, supercap_initial_v=vc0)
    ref = ScalarPlant(p, road, substeps=substeps, supercap_initial_v=vc0, fast=False)
    assert fast.fast and not ref.fast
    s_fast, s_ref = SensorModel(seed=11), SensorModel(seed=11)
    r_max = fast.co.r_max
    bank, seen_r = [], set()
    assert _bits(fast.output_values) == _bits(ref.output_values)
    for k in range(periods):
        r = r_max * ((k * 37) % 257) / 256
        seen_r.add(r)
        ga, gb = _gates(k, pattern)
        fast.advance(r, ga, gb)
        ref.step(r, ga, gb)
        if _bits(fast.output_values) != _bits(ref.output_values):
            diff = [(f, a, b) for f, a, b in zip(OUTPUT_FIELDS, fast.output_values, ref.output_values)
                    if _bits((a,)) != _bits((b,))]
            pytest.fail(f"{p.source} substeps={substeps} period {k}: fast != reference: {diff}")
        assert fast.state == ref.state
        assert s_fast.adc_counts_of(fast) == s_ref.adc_counts(ref.outputs)
        bank.append(fast._vc)
        if k % 97 == 0:
            assert fast.outputs == ref.outputs
    assert fast.outputs == ref.outputs and fast.outputs is fast.outputs
    assert {0.0, r_max} <= seen_r
    return bank


@pytest.mark.parametrize("name", SHIPPED)
@pytest.mark.parametrize("substeps", [2, 10])
def test_fast_path_is_the_reference_bit_for_bit_charging_across_9_v(name, substeps):
    p = load_params(name)
    bank = _run_both(p, iso8608_road("C", 20.0, 4.0, 1e-3, 5), substeps, "up", 8.985)
    # boost 1 stops pushing charge at its 9 V output: the run covers both sides of it
    assert min(bank) < p.storage.boost1_output_v < max(bank)


@pytest.mark.parametrize("name", SHIPPED)
def test_fast_path_is_the_reference_bit_for_bit_discharging_across_4_v(name):
    p = load_params(name)
    bank = _run_both(p, sine_road(0.03, 2.0, 4.0, 1e-3), 2, "down", 4.1)
    assert min(bank) < 4.0 < max(bank)


EFFECTS = {
    "friction": {"effects": {"coulomb_friction_n": 80.0}},
    "offset": {"effects": {"force_offset_n": 25.0}},
    "rectifier": {"effects": {"rectifier_drop_v": 1.2}},
    "all_with_inertia": {"effects": {"coulomb_friction_n": 60.0, "force_offset_n": -15.0, "rectifier_drop_v": 1.4},
                         "eha": {"rotor_inertia_kg_m2": 4e-5}},
    "no_inertia_bypass": {"eha": {"rotor_inertia_kg_m2": 0.0}, "storage": {"discharge_topology": "bypass"}},
    "full_battery": {"storage": {"battery_initial_soc": 0.99995}},
}


@pytest.mark.parametrize("case", sorted(EFFECTS))
@pytest.mark.parametrize("pattern, vc0", [("up", 8.995), ("down", 4.1)])
def test_fast_path_with_the_stateless_effects_is_the_reference(case, pattern, vc0):
    p = load_params("paper_table1").with_values(**EFFECTS[case])
    bank = _run_both(p, sine_road(0.03, 2.0, 4.0, 1e-3), _min_substeps(p, 2), pattern, vc0)
    assert min(bank) < (9.0 if pattern == "up" else 4.0) < max(bank)


def test_full_battery_case_reaches_a_full_battery():
    p = load_params("paper_table1").with_values(**EFFECTS["full_battery"])
    plant = ScalarPlant(p, sine_road(0.03, 2.0, 4.0, 1e-3), substeps=2, supercap_initial_v=9.0)
    for _ in range(1500):
        o = plant.step(4.0, False, True)
    assert o.battery_soc == 1.0 and o.battery_current_a == 0.0


def test_fast_path_paper_literal_form_is_the_reference():
    p = load_params("paper_table1").with_values(eha={"form": "paper_literal"}, effects={"rectifier_drop_v": 1.0})
    assert not PlantCoefficients.from_params(p).plain
    _run_both(p, iso8608_road("B", 10.0, 4.0, 1e-3, 2), 2, "up", 8.985)


def test_divergence_and_bad_resistance_raise_the_same_on_both_paths():
    # open circuit over a 15 cm bump at 20 m/s: the printed C2 v^2 term runs away (test_batch;
    # the end stops, which would catch it, are off)
    p = load_params("paper_table1").with_values(eha={"form": "paper_literal"},
                                                end_stops={"linear_n_per_m": 0.0, "cubic_n_per_m3": 0.0})
    road = bump_road(0.15, 0.5, 20.0, 2.0, 1e-3)
    plants = [ScalarPlant(p, road, substeps=2), ScalarPlant(p, road, substeps=2, fast=False)]
    raised_at = []
    for plant in plants:
        for bad in (-1e-9, plant.co.r_max * (1 + 1e-12), math.nan, math.inf, True, "4", None):
            with pytest.raises(PlantInputError, match="load_resistance_ohm"):
                plant.advance(bad, True, False)
            with pytest.raises(PlantInputError, match="load_resistance_ohm"):
                plant.step(bad, True, False)
        assert plant.output_values[0] == 0.0 and plant.state == (0.0, 0.0, 0.0, 0.0)
        with pytest.raises(SimulationDiverged, match="ran away") as info:
            for k in range(2000):  # noqa: B007 (k is read after the raise)
                plant.advance(plant.co.r_max, False, False)
        raised_at.append((k, str(info.value), plant.state))
    assert raised_at[0] == raised_at[1]


def test_int_resistance_and_truthy_gates_are_taken_as_before():
    p = load_params("paper_table1")
    road = sine_road(0.03, 2.0, 1.0, 1e-3)
    fast, ref = ScalarPlant(p, road, substeps=2), ScalarPlant(p, road, substeps=2, fast=False)
    for k in range(50):
        fast.advance(4, k % 3, [1] if k % 2 else [])
        ref.step(4, k % 3, [1] if k % 2 else [])
        assert _bits(fast.output_values) == _bits(ref.output_values)
    assert type(fast.outputs.load_resistance_ohm) is float and type(fast.outputs.gate_a) is bool


def test_stateful_effects_keep_the_general_path():
    t1 = load_params("paper_table1")
    road = sine_road(0.03, 2.0, 1.0, 1e-3)
    for eff in ({"backlash_m": 1e-3}, {"oil_compressibility_n_per_m": 1e6}, {"sensor_delay_s": 2e-3}):
        plant = ScalarPlant(t1.with_values(effects=eff), road)
        assert not plant.fast
        o = plant.step(4.0, True, False)
        assert o is plant.outputs and o.time_s == plant.output_values[0]


def test_outputs_are_built_lazily_as_the_frozen_dataclass():
    plant = ScalarPlant(load_params("paper_table1"), sine_road(0.03, 2.0, 1.0, 1e-3), substeps=2)
    assert OUTPUT_FIELDS == tuple(f.name for f in dataclasses.fields(PlantOutputs))
    plant.advance(3.0, True, False)
    assert plant._outputs is None                    # nothing built by advance
    o = plant.outputs
    assert o is plant.outputs and o == PlantOutputs(*plant.output_values)
    assert dataclasses.astuple(o) == plant.output_values
    assert outputs_from_values(plant.output_values) == PlantOutputs(*plant.output_values)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.time_s = 1.0
    assert output_index(["time_s", "battery_current_a"]) == (0, len(OUTPUT_FIELDS) - 1)
    with pytest.raises(PlantInputError, match="no_such_field"):
        output_index(["no_such_field"])


def _storage_bits(s):
    return _bits((s.supercap_v, s.battery_soc, s.supercap_terminal_v, s.battery_terminal_v,
                  s.supercap_current_a, s.battery_current_a))


def test_scalar_storage_is_storage_step_bit_for_bit_also_at_the_edges():
    base = StorageCoefficients.from_params(load_params("paper_table1").storage)
    variants = [base, dataclasses.replace(base, bypass=1.0), dataclasses.replace(base, esr=0.0),
                dataclasses.replace(base, r_batt=0.0), dataclasses.replace(base, r_batt=0.0, boost2_v=10.0),
                dataclasses.replace(base, boost2_v=12.0)]
    rng = np.random.default_rng(4)
    vcs = [0.0, 1e-6, 3.99, 4.0, 8.999999, 9.0, 9.5, 10.8] + (rng.random(40) * 11).tolist()
    socs = [0.0, 0.6, 0.9999999, 1.0]
    powers = [0.0, -0.0, 1e-9, 3.0, 35.0, 400.0]
    for sc, dt in itertools.product(variants, (1e-3, 1e-2)):
        fast = ScalarStorage(sc, dt)
        for vc, soc, pw, (a, b) in itertools.product(vcs, socs, powers, GATES):
            a, b = float(a), float(b)
            assert _bits(fast.step(vc, soc, pw, a, b)) == _storage_bits(storage_step(vc, soc, pw, a, b, dt, sc)), \
                (sc, dt, vc, soc, pw, a, b)


def test_block_drawn_noise_is_the_per_sample_draw_sequence():
    """Channel counts and speed counts interleaved across several refills of the block:
    the same integers as one generator call per sample (the code before the blocks)."""
    data = {"schema": "eha-calibration", "version": 1, "adc": {"bits": 12, "vref_v": 3.0},
            "channel": [dict(c) for c in _default_channel_tables()],
            "speed": {"units_per_m_s": 100, "max_count": 65535, "valid_max_m_s": 60.0, "max_step_m_s": 0.5,
                      "noise_sigma_m_s": 0.3}}
    cal = calibration_from_dict(data)
    model = SensorModel(cal, seed=9)
    rng = np.random.default_rng(9)
    values = [2.0, -30.0, 0.01, 7.5, 4.0]
    for k in range(3 * NOISE_BLOCK // 5):
        vals = [v * math.sin(0.01 * k) for v in values]
        expect = [int(c.counts(v, c.noise_sigma * n)) for c, v, n in zip(cal.channels, vals, rng.standard_normal(5))]
        assert model.adc_counts_from_values(vals) == expect
        if k % 3 == 0:
            expect_speed = cal.speed.counts(20.0, 0.3 * float(rng.standard_normal()))
            assert model.speed_count(20.0) == expect_speed


def _default_channel_tables():
    cal = load_calibration()
    keys = ("name", "plant_output", "unit", "sensitivity_v_per_unit", "zero_v", "noise_sigma", "output_min_v",
            "output_max_v", "valid_min_count", "valid_max_count", "stuck_ticks")
    return [{k: getattr(c, k) for k in keys} for c in cal.channels]


def test_adc_counts_of_names_a_bad_plant_output_and_checks_the_value_count():
    tables = _default_channel_tables()
    tables[2]["plant_output"] = "deflection_typo"
    data = {"schema": "eha-calibration", "version": 1, "adc": {"bits": 12, "vref_v": 3.0}, "channel": tables,
            "speed": {"units_per_m_s": 100, "max_count": 65535, "valid_max_m_s": 60.0, "max_step_m_s": 0.5,
                      "noise_sigma_m_s": 0.0}}
    model = SensorModel(calibration_from_dict(data, source="cal.toml"))
    plant = ScalarPlant(load_params("paper_table1"), sine_road(0.03, 2.0, 1.0, 1e-3), substeps=2)
    with pytest.raises(CalibrationError, match="cal.toml.*deflection_typo"):
        model.adc_counts_of(plant)
    with pytest.raises(ValueError, match="4 values for 5 channels"):
        SensorModel().adc_counts_from_values([0.0] * 4)


def test_plant_us_per_period_times_every_mode():
    import time
    for mode in ("advance", "step", "reference"):
        t0 = time.perf_counter()
        us = plant_us_per_period(mode=mode, periods=50, repeats=1)
        call_s = time.perf_counter() - t0
        # the figure is the timed loop's per-period time: 50 of them fit in the call's own wall
        # time, whatever the host did meanwhile (a scale slip of us vs s fails here)
        assert 0.0 < us * 50 * 1e-6 <= call_s, (mode, us, call_s)
    with pytest.raises(ValueError, match="mode"):
        plant_us_per_period(mode="nope")
