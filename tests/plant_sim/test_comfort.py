"""The ISO 2631-1 Wk weighting and the band split of the sprung acceleration (plant_sim.comfort),
and how they enter the run metrics (plant_sim.metrics, the batch simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from plant_sim.batch import simulate_batch
from plant_sim.comfort import BANDS, ComfortSums, band_sos, sos_gain, wk_analog, wk_sos
from plant_sim.eha import PlantCoefficients
from plant_sim.metrics import metrics_from_series
from plant_sim.params import load_params
from plant_sim.road import iso8608_road

# ISO 2631-1:1997 Table 3, the Wk column (weighting factors x 1000) at one-third octave centres
ISO2631_TABLE3_WK = {0.5: 418, 1.0: 482, 2.0: 531, 4.0: 967, 5.0: 1039, 6.3: 1054, 8.0: 1036,
                     12.5: 902, 16.0: 768, 31.5: 405, 50.0: 246, 80.0: 132}


@pytest.mark.parametrize("f_hz, table", sorted(ISO2631_TABLE3_WK.items()))
def test_wk_matches_the_standards_table_3(f_hz, table):
    # the table rounds to 3 digits: the analog definition is within that rounding
    assert abs(wk_analog(f_hz)) * 1000.0 == pytest.approx(table, abs=1.0)
    # the digital filter at the plant's 1 kHz: within 0.5 % up to 16 Hz (prewarped sections),
    # 2 % at 80 Hz where the bilinear transform compresses the band-limiting low pass
    tol = 0.005 if f_hz <= 16.0 else 0.02
    assert float(sos_gain(wk_sos(1000.0), [f_hz], 1000.0)[0]) * 1000.0 == pytest.approx(table, rel=tol)


def test_a_sine_is_weighted_by_wk_and_falls_in_its_band():
    dt, f = 1e-3, 5.0
    t = np.arange(0, 40.0, dt)
    a = 2.0 * np.sin(2 * np.pi * f * t)
    c = ComfortSums(dt)
    c.add_series(a[:20000])            # the tail is judged after the start-up transient
    c.sq = {k: 0.0 * v for k, v in c.sq.items()}
    c.add_series(a[20000:])
    s = c.sigmas(a.size - 20000)
    assert s["sigma_a_wk"] == pytest.approx(2.0 / np.sqrt(2) * abs(wk_analog(f)), rel=5e-3)
    for name, lo, hi in BANDS:     # each band passes the sine by its filter's gain at 5 Hz
        gain = sos_gain(band_sos(lo, hi, 1e3), [f], 1e3)[0]
        assert s[name] == pytest.approx(2.0 / np.sqrt(2) * gain, rel=5e-3, abs=1e-4), name
    assert s["sigma_a_3_7hz"] > 0.98 * 2.0 / np.sqrt(2) > 7 * s["sigma_a_0_3hz"]


def test_band_edges_are_where_they_are_named():
    for _, lo, hi in BANDS:
        sos = band_sos(lo, hi, 1000.0)
        g = sos_gain(sos, [hi] + ([lo] if lo > 0 else []), 1000.0)
        assert np.allclose(g, 1.0 / np.sqrt(2.0), rtol=1e-6)   # -3 dB at both edges (Butterworth)
    assert band_sos(15.0, 50.0, 100.0) is None                  # 50 Hz does not fit a 100 Hz rate


def test_chunks_give_the_whole_series_figures():
    rng = np.random.default_rng(3)
    a = rng.standard_normal((2, 9000))
    whole, parts = ComfortSums(1e-3, (2,)), ComfortSums(1e-3, (2,))
    whole.add_series(a)
    for k in range(0, 9000, 1234):
        parts.add_series(a[:, k:k + 1234])
    for k, v in whole.sigmas(9000).items():
        np.testing.assert_allclose(parts.sigmas(9000)[k], v, rtol=1e-12, err_msg=k)


def test_batch_metrics_are_the_series_metrics():
    """The batch loop's filter states over its chunks give what the recorded series give, and the
    harvested energy is the integral of P_reg."""
    params = load_params("paper_table1")
    road = iso8608_road("C", 20.0, 3.0, 1e-3, 2)
    res = simulate_batch([params], road, policy="passive", resistance_ohm=np.array([6.0]), keep_series=True)
    s = res.series
    m = metrics_from_series(PlantCoefficients.from_params(params), s["sprung_acc_m_s2"][0],
                            s["tyre_dynamic_force_n"][0], s["regen_power_w"][0], s["suspension_velocity_m_s"][0])
    for k in ("sigma_a_wk", "sigma_a_0_3hz", "sigma_a_3_7hz", "sigma_a_7_15hz", "sigma_a_15_50hz"):
        assert res.metrics(0)[k] == pytest.approx(getattr(m, k), rel=1e-9), k
    assert res.metrics(0)["harvested_energy_j"] == pytest.approx(s["regen_power_w"][0].sum() * 1e-3, rel=1e-12)
    # the body's resonance is below 3 Hz, the wheel hop near 10 Hz: most of sigma_a^2 is in the bands
    bands = sum(res.metrics(0)[name] ** 2 for name, _, _ in BANDS)
    assert 0.9 < bands / res.metrics(0)["sigma_a"] ** 2 < 1.1
    # the bank gains what it is charged with (less than what was harvested: boost 1 and ESR losses)
    assert 0 < res.metrics(0)["bank_energy_j"] < res.metrics(0)["harvested_energy_j"]
    assert 0 < res.metrics(0)["eta_actual_damper"] < 1
