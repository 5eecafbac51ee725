"""Structured inputs for the back-to-back run of firmware_py and firmware_c, and the comparison.

A Scenario is what hypothesis draws (and shrinks): a seed, a length, a policy, the shape of the
physical signals and a list of episodes. `inputs(scenario)` turns it into one (ADC status,
5 counts, speed status, speed, reset) tuple per tick, deterministically from the seed:

  - physical signals as random walks around smooth motion: deflection x2-x1 (sum of sines plus
    a mean-reverting walk), body acceleration, unsprung acceleration = body acceleration minus
    the deflection's second derivative, generator current ~ relative velocity; the supercap
    bank follows a piecewise-linear ramp through drawn targets (crossing 4 V and 9 V, some above
    the 10.5 V cut or in the 10-10.5 V hold band); the vehicle speed walks or sweeps the whole
    gain table. Each value becomes a 12-bit count through the calibration (zero, unit per
    count) with a little noise, as the sensor model does.
  - episodes on top, each of a kind below, followed by whatever the scenario does next (the
    fault manager recovers after FAULT_RECOVER_TICKS clean ticks): out-of-band counts on one
    channel, a stuck channel, a hung converter (every channel repeats), stale and error ADC
    frames, unknown status codes, counts anywhere in 0..65535, stale / error / unknown speed
    status, speed jumps and over-range speeds, over-voltage with its hold band, an estimator
    driven off (accelerometer offsets), and a cold restart of both builds.

`run_both` steps a firmware_py and a firmware_c Controller through the same inputs and counts
the ticks whose outputs differ (every output, floats bit for bit); STATS accumulates the counts
for `make c-check`.
"""

from __future__ import annotations

import math
import os
import random
import struct
from array import array
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from firmware_py import constants as C
from firmware_py import hal as H

# the hypothesis profile of the back-to-back run
PROFILE_ENV = "EHA_B2B_PROFILE"      # "ci" (default: fixed seed, short) or "c-check" (>= 1e5 ticks)

settings.register_profile("fw_c_ci", max_examples=24, derandomize=True, database=None, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("fw_c_c-check", max_examples=160, derandomize=True, database=None, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PROFILE = os.environ.get(PROFILE_ENV, "ci")
if PROFILE not in ("ci", "c-check"):
    raise pytest.UsageError(f"{PROFILE_ENV}={PROFILE!r}: expected 'ci' or 'c-check'")
B2B_SETTINGS = settings.get_profile(f"fw_c_{PROFILE}")

STATS = {"vectors_files": 0, "vectors_ticks": 0, "vectors_mismatched_ticks": 0,
         "back_to_back_examples": 0, "back_to_back_ticks": 0, "back_to_back_mismatched_ticks": 0,
         "closed_loop_examples": 0, "closed_loop_ticks": 0, "closed_loop_mismatched_ticks": 0,
         "fault_bits_seen": 0, "em_states_seen": 0}

KINDS = ("adc_range", "adc_stuck", "adc_frozen", "adc_stale", "adc_error", "adc_unknown", "adc_wild",
         "speed_stale", "speed_error", "speed_jump", "speed_over", "overvoltage", "estimator", "reset",
         "adc_clip", "deflection_step", "supercap_zero")
UNKNOWN_STATUSES = (3, 7, 255, -1, 2 ** 31 - 1, -(2 ** 31), 2 ** 40)
LENGTHS = {"adc_stuck": (150, 320), "estimator": (60, 260), "overvoltage": (20, 200), "adc_range": (1, 60),
           "speed_over": (1, 40), "reset": (1, 1), "speed_jump": (1, 1), "adc_clip": (1, 40),
           "deflection_step": (1, 20), "supercap_zero": (1, 4)}
DEFAULT_LENGTH = (1, 12)


@dataclass(frozen=True)
class Episode:
    kind: str
    start: int
    length: int
    arg: int


@dataclass(frozen=True)
class Scenario:
    seed: int
    ticks: int
    policy: int
    amplitude: float            # scale of the motion (1: a rough road)
    speed0: int                 # counts of 0.01 m/s
    speed_sweep: bool           # sweep 0..6000 instead of walking
    supercap_targets: tuple     # volts, visited in turn
    supercap_rate: float        # volts per tick
    episodes: tuple


@st.composite
def episodes(draw, ticks: int):
    kind = draw(st.sampled_from(KINDS))
    lo, hi = LENGTHS.get(kind, DEFAULT_LENGTH)
    return Episode(kind, draw(st.integers(0, max(0, ticks - 1))), draw(st.integers(lo, hi)),
                   draw(st.integers(0, 2 ** 16)))


@st.composite
def scenarios(draw, min_ticks: int = 300, max_ticks: int = 1500):
    ticks = draw(st.integers(min_ticks, max_ticks))
    return Scenario(
        seed=draw(st.integers(0, 2 ** 32 - 1)),
        ticks=ticks,
        policy=draw(st.sampled_from((0, 1, 2))),
        amplitude=draw(st.floats(0.05, 3.0)),
        speed0=draw(st.integers(0, C.SPEED_VALID_MAX_COUNT)),
        speed_sweep=draw(st.booleans()),
        supercap_targets=tuple(draw(st.lists(st.floats(2.5, 11.2), min_size=1, max_size=6))),
        supercap_rate=draw(st.floats(0.0005, 0.05)),
        episodes=tuple(draw(st.lists(episodes(ticks), max_size=6))),
    )


def _count(ch: int, value: float, noise: float, rng: random.Random) -> int:
    n = int(round(value / C.ADC_UNIT_PER_COUNT[ch] + C.ADC_ZERO_COUNT[ch] + rng.gauss(0.0, noise)))
    return 0 if n < 0 else (H.ADC_MAX_COUNT if n > H.ADC_MAX_COUNT else n)


def inputs(sc: Scenario) -> list[tuple]:
    """One (adc_status, counts, speed_status, speed_raw, mode_status, mode_raw, reset) per tick.
    The drive-mode input is a vehicle frame every 100 ticks (HAL_STALE between): mostly a
    valid mode drawn at random (so switches, cross-fades and requests inside a fade happen),
    else a value that names no mode, a lost frame (HAL_ERROR) or an unknown status."""
    rng = random.Random(sc.seed)
    dt = C.CONTROL_PERIOD_S
    a = sc.amplitude
    # smooth motion: three sines in the deflection, two in the body
    defl_modes = [(a * rng.uniform(0.5e-3, 6e-3), 2 * math.pi * rng.uniform(0.8, 14.0), rng.uniform(0, 6.3))
                  for _ in range(3)]
    body_modes = [(a * rng.uniform(0.2, 2.5), 2 * math.pi * rng.uniform(0.5, 3.0), rng.uniform(0, 6.3))
                  for _ in range(2)]
    amps_per_m_s = rng.uniform(5.0, 40.0)
    walk = [0.0, 0.0, 0.0, 0.0]          # mean-reverting walks on defl, body acc, unsprung acc, current
    walk_sigma = (a * 2e-4, a * 0.05, a * 0.3, a * 0.05)
    noise = rng.uniform(0.2, 1.5)        # LSB
    usc = sc.supercap_targets[0] - rng.uniform(-1.0, 1.0)
    target_i = 0
    speed = sc.speed0
    speed_dir = 1
    by_tick: dict[int, list[Episode]] = {}
    for ep in sc.episodes:
        for k in range(ep.start, min(sc.ticks, ep.start + ep.length)):
            by_tick.setdefault(k, []).append(ep)
    held = [2048, 2048, 2048, 0, 2048]
    held_speed = speed
    stuck_value = {}
    out = []
    for k in range(sc.ticks):
        t = k * dt
        defl = sum(A * math.sin(w * t + p) for A, w, p in defl_modes)
        defl_v = sum(A * w * math.cos(w * t + p) for A, w, p in defl_modes)
        defl_a = -sum(A * w * w * math.sin(w * t + p) for A, w, p in defl_modes)
        body = sum(A * math.sin(w * t + p) for A, w, p in body_modes)
        for i in range(4):
            walk[i] = 0.995 * walk[i] + rng.gauss(0.0, walk_sigma[i])
        # supercap ramp toward the current target, then the next one
        target = sc.supercap_targets[target_i]
        if abs(target - usc) <= sc.supercap_rate:
            usc = target
            target_i = (target_i + 1) % len(sc.supercap_targets)
        else:
            usc += sc.supercap_rate if target > usc else -sc.supercap_rate
        # speed: a walk within the step limit, or a sweep over the whole table
        if sc.speed_sweep:
            speed += speed_dir * 40
            if speed >= C.SPEED_VALID_MAX_COUNT or speed <= 0:
                speed_dir = -speed_dir
                speed = max(0, min(C.SPEED_VALID_MAX_COUNT, speed))
        else:
            speed = max(0, min(C.SPEED_VALID_MAX_COUNT, speed + rng.randint(-3, 3)))
        values = [body + walk[1], body - defl_a + walk[2], defl + walk[0], usc,
                  amps_per_m_s * defl_v + walk[3]]
        adc_status = H.HAL_OK
        speed_status = H.HAL_OK
        speed_raw = speed
        reset = False
        mode_status, mode_raw = H.HAL_STALE, 0
        if k % 100 == 0 or rng.random() < 0.002:
            r = rng.random()
            if r < 0.75:
                mode_status, mode_raw = H.HAL_OK, rng.randint(0, 2)
            elif r < 0.85:
                mode_status, mode_raw = H.HAL_OK, rng.randint(3, 0xFF)
            elif r < 0.95:
                mode_status, mode_raw = H.HAL_ERROR, rng.randint(0, 0xFF)
            else:
                mode_status, mode_raw = UNKNOWN_STATUSES[rng.randrange(len(UNKNOWN_STATUSES))], 1
        eps = by_tick.get(k, ())
        for ep in eps:                      # episodes that change the physical values
            if ep.kind == "estimator":
                if ep.arg % 2:          # both accelerometers read 30 m/s^2 high
                    values[0] += 30.0
                    values[1] += 30.0
                else:                   # the unsprung one reads 150 m/s^2 high
                    values[1] += 150.0
            elif ep.kind == "overvoltage":
                values[3] = 10.6 + (ep.arg % 8) * 0.1 if k - ep.start < ep.length // 2 else 10.0 + (ep.arg % 5) * 0.1
        counts = [_count(i, values[i], noise if i != H.ADC_SUPERCAP_V else 0.3, rng) for i in range(5)]
        for ep in eps:                      # episodes on the counts, the statuses and the speed
            kind = ep.kind
            if kind == "adc_range":
                ch = ep.arg % 5
                low = ep.arg % 2 == 0 and C.ADC_VALID_MIN[ch] > 0
                counts[ch] = rng.randint(0, C.ADC_VALID_MIN[ch] - 1) if low else \
                    rng.randint(C.ADC_VALID_MAX[ch] + 1, H.ADC_MAX_COUNT)
            elif kind == "adc_stuck":
                ch = ep.arg % 3
                counts[ch] = stuck_value.setdefault((ep.start, ch), counts[ch])
            elif kind == "adc_frozen":
                counts = list(held)
            elif kind == "adc_stale":
                adc_status = H.HAL_STALE
                counts = list(held)
            elif kind == "adc_error":
                adc_status = H.HAL_ERROR
                counts = [rng.randint(0, 0xFFFF) for _ in range(5)]
            elif kind == "adc_unknown":
                adc_status = UNKNOWN_STATUSES[ep.arg % len(UNKNOWN_STATUSES)]
            elif kind == "adc_clip":          # a measurement at its sensor's full scale: in band, clipped
                ch = ep.arg % 3
                counts[ch] = C.ADC_CLIP_MAX[ch] if ep.arg % 2 else C.ADC_CLIP_MIN[ch]
            elif kind == "deflection_step":   # the deflection leaps across its band, short of clipping
                lo_c, hi_c = C.ADC_CLIP_MIN[H.ADC_DEFLECTION], C.ADC_CLIP_MAX[H.ADC_DEFLECTION]
                counts[H.ADC_DEFLECTION] = hi_c - 1 - ep.arg % 64 if ep.arg % 2 else lo_c + 1 + ep.arg % 64
            elif kind == "supercap_zero":     # the bank reads 0 V (in its band: an empty bank is valid)
                counts[H.ADC_SUPERCAP_V] = C.ADC_VALID_MIN[H.ADC_SUPERCAP_V]
            elif kind == "adc_wild":
                counts = [rng.randint(0, 0xFFFF) if rng.random() < 0.5 else c for c in counts]
            elif kind == "speed_stale":
                speed_status = H.HAL_STALE
                speed_raw = held_speed
            elif kind == "speed_error":
                speed_status = H.HAL_ERROR if ep.arg % 2 else UNKNOWN_STATUSES[ep.arg % len(UNKNOWN_STATUSES)]
                speed_raw = rng.randint(0, 0xFFFF)
            elif kind == "speed_jump":
                speed = max(0, min(C.SPEED_VALID_MAX_COUNT, speed + (1 if ep.arg % 2 else -1)
                                   * (C.SPEED_MAX_STEP_COUNT + 1 + ep.arg % 500)))
                speed_raw = speed
            elif kind == "speed_over":
                speed_raw = C.SPEED_VALID_MAX_COUNT + 1 + ep.arg % (0xFFFF - C.SPEED_VALID_MAX_COUNT)
            elif kind == "reset":
                reset = True
        if adc_status in (H.HAL_OK, H.HAL_STALE):
            held = counts
        if speed_status in (H.HAL_OK, H.HAL_STALE):
            held_speed = speed_raw
        out.append((adc_status, tuple(counts), speed_status, speed_raw, mode_status, mode_raw, reset))
    return out


_f32 = struct.Struct("<f")


def outputs(ctl) -> tuple:
    """Every output of a Controller (either build); the floats as their float32 bits."""
    return (ctl.digipot_code, bool(ctl.gate_a), bool(ctl.gate_b), ctl.fault, ctl.em_state, ctl.adc_clipped,
            ctl.speed_bin, ctl.drive_mode, ctl.mode_fading, ctl.mode_rejects,
            _f32.pack(ctl.force_cmd_n), ctl.estimate.tobytes())


def run_both(py, c, ticks: list[tuple]) -> tuple[int, int, str | None]:
    """Step both controllers through the ticks; (ticks, mismatched ticks, first difference)."""
    bad = 0
    first = None
    faults = 0
    states = 0
    for k, (adc_status, counts, speed_status, speed_raw, mode_status, mode_raw, reset) in enumerate(ticks):
        if reset:
            py.reset()
            c.reset()
        fp = py.step(adc_status, array("H", counts), speed_status, speed_raw, mode_status, mode_raw)
        fc = c.step(adc_status, counts, speed_status, speed_raw, mode_status, mode_raw)
        op = outputs(py)
        oc = outputs(c)
        faults |= fp
        states |= 1 << py.em_state
        if fp != fc or op != oc:
            bad += 1
            if first is None:
                ins = (adc_status, counts, speed_status, speed_raw, mode_status, mode_raw, reset)
                first = (f"tick {k}: inputs {ins}: "
                         f"python {op} (fault {fp}), c {oc} (fault {fc})")
    STATS["fault_bits_seen"] |= faults
    STATS["em_states_seen"] |= states
    return len(ticks), bad, first


def _curated() -> dict[str, Scenario]:
    """One fixed scenario per episode kind (two episodes of it, the second after the fault
    manager has recovered from the first), and the supercap cycles across 4 V and 9 V: the
    floor under what hypothesis explores."""
    out = {}
    for i, kind in enumerate(KINDS):
        lo, hi = LENGTHS.get(kind, DEFAULT_LENGTH)
        out[kind] = Scenario(seed=1000 + i, ticks=900, policy=i % 3, amplitude=1.0, speed0=1000 + 300 * i,
                             speed_sweep=False, supercap_targets=(6.0,), supercap_rate=0.01,
                             episodes=(Episode(kind, 150, hi, 2 * i + 1), Episode(kind, 150 + hi + 160, lo, 2 * i)))
    # the bank reading 0 V now and then through charge and discharge (gate A, then gate B, on)
    out["supercap_zero_gated"] = Scenario(seed=78, ticks=2500, policy=0, amplitude=0.5, speed0=2000, speed_sweep=False,
                                          supercap_targets=(9.4, 3.6, 9.2, 3.9), supercap_rate=0.01,
                                          episodes=tuple(Episode("supercap_zero", t, 1, t)
                                                         for t in range(40, 2500, 61)))
    out["supercap_4v_9v"] = Scenario(seed=77, ticks=2500, policy=0, amplitude=0.5, speed0=2000, speed_sweep=True,
                                     supercap_targets=(9.4, 3.6, 9.2, 3.9, 10.2, 3.8), supercap_rate=0.01,
                                     episodes=())
    return out


CURATED = _curated()
