"""plant_sim.sensors.SensorModel's per-sample path (plain floats) gives the counts of the
numpy formula it replaced, bit for bit (golden vectors depend on them): same seed, same noise
draws, round-half-even, the sensor's output limits, +-inf."""

from __future__ import annotations

import dataclasses

import numpy as np

from plant_sim.sensors import SensorModel, load_calibration


def _numpy_counts(model: SensorModel, values, rng) -> list[int]:
    v = np.asarray(values, dtype=float) + model._sigma * rng.standard_normal(len(model._sigma))
    ideal = np.clip(v * model._scale + model._zero, model._out_lo, model._out_hi)
    return [int(n) for n in np.clip(np.rint(ideal), 0.0, model._max)]


def test_counts_match_the_numpy_formula_with_noise():
    model, rng, gen = SensorModel(seed=11), np.random.default_rng(11), np.random.default_rng(3)
    for i in range(20000):
        values = (gen.standard_normal(5) * gen.choice([1e-3, 1.0, 30.0, 1e3, 1e6])).tolist()
        if i % 500 == 0:
            values[1], values[4] = float("inf"), -float("inf")
        assert model.adc_counts_from_values(values) == _numpy_counts(model, values, rng), values


def test_half_counts_round_to_even_without_noise():
    cal = load_calibration()
    quiet = dataclasses.replace(cal, channels=tuple(dataclasses.replace(c, noise_sigma=0.0) for c in cal.channels))
    model, rng = SensorModel(quiet, seed=0), np.random.default_rng(0)
    for k in range(-3, 4100, 7):
        # values landing on (or next to) k + 0.5 counts on every channel
        values = [((k + 0.5) - z) / s for s, z in zip(model._scale.tolist(), model._zero.tolist())]
        assert model.adc_counts_from_values(values) == _numpy_counts(model, values, rng), k
