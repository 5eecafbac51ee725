import dataclasses

import pytest

from eha_common.errors import InputError
from plant_sim.params import load_params
from plant_sim.plant import PlantOutputs, ScalarPlant
from plant_sim.road import iso8608_road, sine_road

REQUIRED = ("time_s sprung_acc_m_s2 unsprung_acc_m_s2 suspension_deflection_m suspension_velocity_m_s "
            "sprung_velocity_m_s unsprung_velocity_m_s tyre_deflection_m tyre_dynamic_force_n "
            "road_displacement_m actuator_force_n generator_current_a generator_emf_v regen_power_w "
            "supercap_voltage_v battery_voltage_v battery_soc").split()


@pytest.fixture(scope="module")
def t1():
    return load_params("paper_table1")


def test_outputs_carry_the_shared_interface_fields(t1):
    names = {f.name for f in dataclasses.fields(PlantOutputs)}
    assert set(REQUIRED) <= names
    plant = ScalarPlant(t1, iso8608_road("C", 20, 1, 1e-3, 0), supercap_initial_v=8.9)
    assert plant.outputs.time_s == 0.0 and plant.outputs.supercap_voltage_v == 8.9
    o = plant.step(4.0, True, False)
    assert o is plant.outputs and o.time_s == pytest.approx(1e-3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.time_s = 3.0


@pytest.mark.parametrize("topology, expect_regen", [("literal", False), ("bypass", True)])
def test_discharge_gap(t1, topology, expect_regen):
    """docs/physics.md#item-10: MOSFET A off + B on (bank discharging). Literal topology: the
    generator is open circuit, current and regen are exactly 0 and only cs + pipeline damp.
    "bypass": the generator keeps its load path."""
    p = t1.with_values(storage={"discharge_topology": topology})
    plant = ScalarPlant(p, sine_road(0.03, 2.0, 1.0, 1e-3), supercap_initial_v=9.0)
    currents, regen = [], []
    for _ in range(500):
        o = plant.step(4.0, False, True)
        currents.append(o.generator_current_a)
        regen.append(o.regen_power_w)
        assert o.generator_emf_v >= 0
    if expect_regen:
        assert max(regen) > 10.0 and max(currents) > 1.0
    else:
        assert max(currents) == 0.0 and max(regen) == 0.0
        assert o.generator_emf_v > 0 and not o.generator_loaded
    # the bank discharged into the battery through boost 2 either way
    assert o.supercap_voltage_v < 9.0 and o.battery_current_a > 0


def test_both_gates_off_is_open_circuit_in_either_topology(t1):
    for topology in ("literal", "bypass"):
        p = t1.with_values(storage={"discharge_topology": topology})
        plant = ScalarPlant(p, sine_road(0.03, 2.0, 0.5, 1e-3))
        for _ in range(300):
            o = plant.step(4.0, False, False)
        assert o.regen_power_w == 0.0 and o.supercap_voltage_v == pytest.approx(p.storage.supercap_initial_v)


def test_charging_raises_the_bank_voltage(t1):
    plant = ScalarPlant(t1, sine_road(0.03, 2.0, 2.0, 1e-3))
    e_in = e_esr = 0.0
    for _ in range(2000):
        o = plant.step(4.0, True, False)
        e_in += o.regen_power_w * 1e-3
        e_esr += o.supercap_current_a ** 2 * t1.storage.supercap_esr_ohm * 1e-3
    st = t1.storage
    # the bank's own (open-circuit) voltage from the terminal voltage minus the ESR drop
    v_end = o.supercap_voltage_v - o.supercap_current_a * st.supercap_esr_ohm
    stored = 0.5 * st.supercap_capacitance_f * (v_end ** 2 - st.supercap_initial_v ** 2)
    assert v_end > st.supercap_initial_v
    # boost 1 passes eta1 of the regen energy; of that the ESR takes i^2 ESR (1 % for the
    # end-of-period sampling of the regen power against the plant's RK4 mean)
    assert stored + e_esr == pytest.approx(st.boost1_efficiency * e_in, rel=0.01)


@pytest.mark.parametrize("fast", [True, False])
def test_the_bank_voltage_is_the_terminal_voltage_without_the_esr_drop(t1, fast):
    """supercap_bank_v is the capacitance's own voltage: a period's terminal voltage is the bank
    at the period's start plus the ESR drop of its current; the bank rises while it charges."""
    plant = ScalarPlant(t1, sine_road(0.03, 2.0, 1.0, 1e-3), supercap_initial_v=8.95, fast=fast)
    assert plant.supercap_bank_v == 8.95
    esr = t1.storage.supercap_esr_ohm
    drops = []
    for _ in range(600):
        before = plant.supercap_bank_v
        o = plant.step(4.0, True, False)
        assert o.supercap_voltage_v == pytest.approx(before + o.supercap_current_a * esr, abs=1e-12)
        drops.append(o.supercap_voltage_v - plant.supercap_bank_v)
    assert plant.supercap_bank_v > 8.95
    assert max(drops) > 0.1   # the terminal voltage sits well above the bank's during a charge pulse


@pytest.mark.parametrize("kwargs, match", [
    (dict(control_period_s=0.0), "control_period_s"),
    (dict(substeps=0), "substeps"),
    (dict(supercap_initial_v=11.0), "supercap_initial_v"),
])
def test_bad_plant_construction(t1, kwargs, match):
    with pytest.raises(InputError, match=match):
        ScalarPlant(t1, sine_road(0.03, 2.0, 1.0, 1e-3), **kwargs)


def test_out_of_range_resistance_is_refused_not_clamped(t1):
    plant = ScalarPlant(t1, sine_road(0.03, 2.0, 1.0, 1e-3))
    with pytest.raises(InputError, match="load_resistance_ohm = 60.0"):
        plant.step(60.0, True, False)
    with pytest.raises(InputError, match="load_resistance_ohm"):
        plant.step(float("nan"), True, False)
