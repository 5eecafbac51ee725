import itertools

import numpy as np
import pytest

from plant_sim.batch import STORAGE_PERIODS, simulate_batch
from plant_sim.params import load_params
from plant_sim.road import iso8608_road
from plant_sim.storage import StorageCoefficients, battery_ocv, load_path, storage_step


@pytest.fixture(scope="module")
def t1():
    return load_params("paper_table1")


def test_load_path_truth_table():
    rows = {(a, b, byp): load_path(float(a), float(b), float(byp))
            for a, b, byp in itertools.product((0, 1), repeat=3)}
    assert rows[(1, 0, 0)] == rows[(1, 1, 0)] == rows[(1, 0, 1)] == 1.0
    assert rows[(0, 1, 0)] == 0.0          # literal topology, discharging: the gap
    assert rows[(0, 1, 1)] == 1.0          # bypass keeps the generator loaded
    assert rows[(0, 0, 0)] == rows[(0, 0, 1)] == 0.0   # safe state: open circuit


def test_float_and_array_forms_are_the_same_law(t1):
    sc_f = StorageCoefficients.from_params(t1.storage)
    sets = [t1.storage, t1.with_values(storage={"discharge_topology": "bypass"}).storage, t1.storage]
    sc_a = StorageCoefficients.stack(sets)
    vc = np.array([4.5, 8.0, 9.5])
    soc = np.array([0.2, 0.6, 0.999999])
    p = np.array([35.0, 20.0, 0.0])
    for a, b in itertools.product((0.0, 1.0), repeat=2):
        arr = storage_step(vc, soc, p, np.full(3, a), np.full(3, b), 1e-2, sc_a)
        for j in range(3):
            sc_j = StorageCoefficients.from_params(sets[j])
            one = storage_step(float(vc[j]), float(soc[j]), float(p[j]), a, b, 1e-2, sc_j)
            for field in ("supercap_v", "battery_soc", "supercap_current_a", "battery_current_a"):
                assert getattr(one, field) == pytest.approx(float(getattr(arr, field)[j]), rel=1e-12, abs=1e-15)
    assert sc_f.bypass == 0.0


def test_boost2_delivers_its_rated_power_into_the_battery(t1):
    st = t1.storage
    sc = StorageCoefficients.from_params(st)
    s = storage_step(9.0, 0.6, 0.0, 0.0, 1.0, 1e-3, sc)
    v_batt_side = (battery_ocv(0.6, sc) + st.series_diode_drop_v
                   + s.battery_current_a * st.battery_internal_resistance_ohm)
    assert s.battery_current_a * v_batt_side == pytest.approx(st.boost2_efficiency * st.boost2_max_power_w, rel=1e-9)
    # the bank gives boost 2's input power plus its own ESR loss
    e_drop = 0.5 * st.supercap_capacitance_f * (9.0 ** 2 - s.supercap_v ** 2)
    esr = s.supercap_current_a ** 2 * st.supercap_esr_ohm * 1e-3
    assert e_drop == pytest.approx(st.boost2_max_power_w * 1e-3 + esr, rel=1e-9)
    assert s.battery_soc > 0.6 and s.battery_terminal_v > battery_ocv(0.6, sc)


def test_full_battery_takes_no_charge_and_bypass_feeds_boost2_first(t1):
    sc = StorageCoefficients.from_params(t1.storage)
    assert storage_step(9.0, 1.0, 0.0, 0.0, 1.0, 1e-3, sc).battery_current_a == 0.0
    byp = StorageCoefficients.from_params(t1.with_values(storage={"discharge_topology": "bypass"}).storage)
    s = storage_step(9.0, 0.6, 20.0, 0.0, 1.0, 1e-3, byp)
    bank_w = 0.5 * t1.storage.supercap_capacitance_f * (9.0 ** 2 - s.supercap_v ** 2) / 1e-3
    # boost 2 takes 30 W: 0.9 x 20 W from the generator, the rest (plus ESR loss) from the bank
    assert bank_w == pytest.approx(30.0 - 18.0, rel=0.01)


def test_discharge_gap_in_the_batch(t1):
    """The paper's 4 V / 9 V cycle in the batch: starting just below 9 V the bank reaches it,
    MOSFET A opens and, with the literal topology, regeneration stops for the rest of the
    run (the bank needs ~25 s at 30 W to fall to 4 V). The bypass topology keeps
    regenerating and keeps the EHA's damping."""
    road = iso8608_road("C", 20.0, 4.0, 1e-3, 0)
    sets = [t1, t1.with_values(storage={"discharge_topology": "bypass"})]
    res = simulate_batch(sets, road, policy="passive", keep_series=True, supercap_initial_v=8.98)
    gate_a = res.series["gate_a"]
    assert gate_a[:, 0].all() == 1.0 and not gate_a[:, -1].any()      # both switched to discharge
    switch = int(np.argmin(gate_a[0]))
    p_lit, p_byp = res.series["regen_power_w"]
    assert switch < 2000
    assert np.all(p_lit[switch + 1:] == 0.0)
    assert p_byp[switch + 1:].mean() > 20.0
    assert res.sigma_a[0] != res.sigma_a[1]
    # the batch advances the storage every STORAGE_PERIODS periods: compare at those instants
    sp = STORAGE_PERIODS
    assert np.all(np.diff(res.series["supercap_voltage_v"][0, switch + 2 * sp::sp]) < 0)
