import math

import numpy as np
import pytest
from scipy.signal import welch

from eha_common.errors import InputError
from plant_sim.road import N00_PER_M, ROAD_CLASSES_G0_M3, RoadError, bump_road, iso8608_psd_m3, iso8608_road, sine_road


def test_class_table_is_iso8608():
    assert ROAD_CLASSES_G0_M3["A"] == pytest.approx(16e-6)
    assert ROAD_CLASSES_G0_M3["C"] == pytest.approx(256e-6)
    assert ROAD_CLASSES_G0_M3["H"] == pytest.approx(262144e-6)


@pytest.mark.parametrize("kwargs, match", [
    (dict(road_class="Z"), r"road class 'Z'"),
    (dict(speed_m_s=-1.0), r"speed_m_s = -1.0"),
    (dict(duration_s=-2.0), r"duration_s = -2.0"),
    (dict(dt_s=0.0), r"dt_s = 0.0"),
    (dict(seed=-3), r"seed = -3"),
])
def test_bad_road_input_names_the_value(kwargs, match):
    args = dict(road_class="C", speed_m_s=20.0, duration_s=1.0, dt_s=1e-3, seed=0) | kwargs
    with pytest.raises(RoadError, match=match):
        iso8608_road(**args)
    assert issubclass(RoadError, InputError)


def test_seeded_and_speed_dependent():
    a = iso8608_road("C", 20, 2, 1e-3, 7)
    b = iso8608_road("C", 20, 2, 1e-3, 7)
    c = iso8608_road("C", 10, 2, 1e-3, 7)
    assert np.array_equal(a.z_m, b.z_m)
    assert not np.allclose(a.z_m, c.z_m)
    # the road velocity integrates exactly to the displacement samples (what the tyre sees)
    assert np.allclose(np.cumsum(a.zdot_m_s[:-1]) * a.dt_s, a.z_m[1:] - a.z_m[0], atol=1e-12)


def test_at_is_a_zero_order_hold_and_holds_past_the_end():
    r = iso8608_road("B", 15, 1.0, 1e-2, 1)
    z, zd = r.at(0.034)
    assert z == r.z_m[3] and zd == r.zdot_m_s[3]
    z_end, zd_end = r.at(5.0)
    assert z_end == r.z_m[-1] and zd_end == 0.0
    zs, _ = r.at(np.array([0.0, 0.0099, 0.01]))
    assert list(zs) == [r.z_m[0], r.z_m[0], r.z_m[1]]


def _band_ratios(road, speed, lo_hz, hi_hz, reference):
    fs = 1.0 / road.dt_s
    f, pxx = welch(road.z_m, fs=fs, nperseg=2 ** 15)
    edges = np.geomspace(lo_hz, hi_hz, 7)
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (f >= a) & (f < b)
        # ISO temporal PSD: Gd(f) = Gd(n = f/u) / u
        ref = reference(f[sel] / speed) / speed
        out.append(pxx[sel].mean() / ref.mean())
    return np.array(out)


def test_psd_matches_iso8608_over_0p1_to_10_hz():
    """One-sided Welch PSD of a long record against Gd(n) = G0 (n/n0)^-2, f = n u, in six
    log-spaced bands over 0.1-10 Hz. Speed 1 m/s puts the model's lower cut-off n00 u at
    0.011 Hz, so the pure power law holds over the whole band to ~1 %. 4000 s at 500 Hz with
    65 s Hann segments: >= 100 averages and >= 6 bins in the narrowest band, so the band means
    scatter by ~4 %; 10 % is the tolerance."""
    u = 1.0
    for conv, factor in (("iso", 1.0), ("erratum1", 2.0)):
        road = iso8608_road("C", u, 4000.0, 2e-3, 3, convention=conv)
        ratios = _band_ratios(road, u, 0.1, 10.0, lambda n: iso8608_psd_m3("C", n)) / factor
        assert np.all(np.abs(ratios - 1.0) < 0.10), (conv, ratios)


def test_psd_at_20_m_s_follows_the_filtered_spectrum():
    """At the paper's 20 m/s the n00 cut-off (0.22 Hz) shapes the low end: the record follows
    the model's own spectrum G0 n0^2 u / (f^2 + (n00 u)^2) (iso convention) over 0.1-10 Hz."""
    u = 20.0
    road = iso8608_road("D", u, 2000.0, 2e-3, 5, convention="iso")
    g0 = ROAD_CLASSES_G0_M3["D"]
    ratios = _band_ratios(road, u, 0.1, 10.0,
                          lambda n: g0 * 0.1 ** 2 / (n ** 2 + N00_PER_M ** 2))
    assert np.all(np.abs(ratios - 1.0) < 0.10), ratios


def test_bump_and_sine():
    b = bump_road(0.05, 2.0, 10.0, 2.0, 1e-3, start_s=0.5)
    assert b.z_m.max() == pytest.approx(0.05, rel=1e-3)
    assert b.z_m[b.t_s < 0.5].max() == 0.0 and b.z_m[b.t_s > 0.71].max() == 0.0
    s = sine_road(0.03, 2.0, 10.0, 1e-3)
    assert s.z_m.max() == pytest.approx(0.03, rel=1e-4)
    k = int(0.125 / 1e-3)
    assert s.z_m[k] == pytest.approx(0.03 * math.sin(2 * math.pi * 2.0 * 0.125))
    with pytest.raises(RoadError, match="length_m"):
        bump_road(0.05, 0.0, 10.0, 2.0, 1e-3)


def test_readings_of_eq3_scale_the_same_noise():
    """n0 and G0 only scale the filter's input (same seed, same noise): z scales by n0 and by
    sqrt(G0); n00 = 0 drops the cut-off, so the road drifts further than with it."""
    kw = dict(road_class="C", speed_m_s=20.0, duration_s=5.0, dt_s=1e-3, seed=4)
    base = iso8608_road(**kw)
    printed = iso8608_road(**kw, n0_per_m=1.0)
    np.testing.assert_allclose(printed.z_m, 10.0 * base.z_m, rtol=1e-12, atol=1e-15)
    upper = iso8608_road(**kw, g0_scale=2.0)
    np.testing.assert_allclose(upper.z_m, math.sqrt(2.0) * base.z_m, rtol=1e-12, atol=1e-15)
    iso = iso8608_road(**kw, convention="iso")
    np.testing.assert_allclose(iso.z_m, base.z_m / math.sqrt(2.0), rtol=1e-12, atol=1e-15)
    pure = iso8608_road(**kw, n00_per_m=0.0)
    # without the cut-off each step adds the noise term only; with it the road also forgets a dt of itself
    a_dt = 2 * math.pi * N00_PER_M * 20.0 * 1e-3
    np.testing.assert_allclose(base.z_m[1:] - (1 - a_dt) * base.z_m[:-1], np.diff(pure.z_m), rtol=1e-9, atol=1e-15)
    assert np.std(pure.z_m) > np.std(base.z_m)


@pytest.mark.parametrize("kwargs, match", [
    (dict(n0_per_m=0.0), r"n0_per_m = 0.0"),
    (dict(g0_scale=-1.0), r"g0_scale = -1.0"),
    (dict(n00_per_m=-0.1), r"n00_per_m = -0.1"),
])
def test_bad_eq3_reading_names_the_value(kwargs, match):
    with pytest.raises(RoadError, match=match):
        iso8608_road("C", 20.0, 1.0, 1e-3, 0, **kwargs)
