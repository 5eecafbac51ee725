"""The firmware's hung-converter check (all noise-checked ADC channels repeating at once),
which lets the frozen-sensor fault of the matrix reach the safe state within the stale limit
instead of a single channel's stuck_ticks."""

from __future__ import annotations

import random

from firmware_py import constants
from firmware_py.controller import FAULT_ADC_STUCK, Controller
from firmware_py.hal import HAL_OK, HAL_STALE

SPEED = 2000


def _noisy(rng: random.Random) -> list[int]:
    return [2048 + rng.randint(-3, 3), 2048 + rng.randint(-3, 3), 2048 + rng.randint(-4, 4), 1700, 2048]


def _warm(ctl: Controller, rng: random.Random, ticks: int = 400) -> list[int]:
    counts = _noisy(rng)
    for _ in range(ticks):
        counts = _noisy(rng)
        ctl.step(HAL_OK, counts, HAL_OK, SPEED)
    return counts


def test_all_noisy_channels_frozen_trips_after_the_stale_limit():
    rng = random.Random(5)
    ctl = Controller()
    last = _warm(ctl, rng)
    assert not ctl.fault & FAULT_ADC_STUCK
    for i in range(1, constants.FAULT_STALE_TICKS + 2):
        ctl.step(HAL_OK, last, HAL_OK, SPEED)  # the converter delivers its last conversion again
        tripped = bool(ctl.fault & FAULT_ADC_STUCK)
        assert tripped == (i > constants.FAULT_STALE_TICKS), i
    assert (ctl.gate_a, ctl.gate_b, ctl.digipot_code) == (False, False, constants.DIGIPOT_PASSIVE_CODE)


def test_one_channel_repeating_or_stale_samples_do_not_trip_it():
    rng = random.Random(6)
    ctl = Controller()
    last = _warm(ctl, rng)
    for _ in range(20):  # one channel repeats (well below its stuck_ticks), the others move
        c = _noisy(rng)
        c[0] = last[0]
        ctl.step(HAL_OK, c, HAL_OK, SPEED)
    assert not ctl.fault & FAULT_ADC_STUCK
    last = _warm(ctl, rng, 150)
    for _ in range(constants.FAULT_STALE_TICKS):  # HAL_STALE: the same buffer, but not a new sample
        ctl.step(HAL_STALE, last, HAL_OK, SPEED)
    ctl.step(HAL_OK, _noisy(rng), HAL_OK, SPEED)
    assert not ctl.fault & FAULT_ADC_STUCK


def test_chance_repeats_of_all_channels_at_once_stay_below_the_limit():
    # 20 s of 1 kHz samples with the calibration-sized noise of the noisy channels (sigma
    # 2..4 counts): the rule never trips by chance
    rng = random.Random(7)
    ctl = Controller()
    for _ in range(20_000):
        c = [2048 + round(rng.gauss(0, 2.0)), 2048 + round(rng.gauss(0, 3.0)), 2048 + round(rng.gauss(0, 4.0)),
             1700, 2048]
        ctl.step(HAL_OK, c, HAL_OK, SPEED)
        assert not ctl.fault & FAULT_ADC_STUCK
