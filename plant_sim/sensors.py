"""The controller's inputs as the hardware delivers them: calibration file and sensor model.

`plant_sim/data/calibration.toml` is the single source of every ADC channel's scale, offset,
valid band, noise and stuck rule, and of the vehicle-speed input's scale. This module loads and
validates it (`load_calibration`) and turns physical values into what the DSP reads
(`SensorModel`): volts = zero_v + sensitivity * (value + white noise), limited to the sensor's
own output range (output_min_v .. output_max_v: a healthy sensor beyond its range reads its
full-scale count), counts = round(volts / vref * 4095), saturated to 0..4095. `eha gains`
generates the firmware's conversion constants from the same file, so the simulated plant and
the firmware agree by construction.

Channel order is firmware_py/hal.py's ADC_* order (checked by `eha gains` and the tests).

Per-period use by the plant process: `SensorModel.adc_counts_of(plant)` gives the counts of
`adc_counts(plant.outputs)` for a plant_sim.plant.ScalarPlant without the PlantOutputs being
built: it reads the channels' `plant_output` fields from `plant.output_values` (positions from
plant_sim.plant.output_index, mapped once). The noise normals are drawn from the seeded
generator in blocks and handed out in draw order, so every seeded run gets the same numbers,
channel for channel, as one standard_normal(n) call per sample would give.
"""

from __future__ import annotations

import hashlib
import json
import operator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from eha_common.errors import InputError
from eha_common.tomlfields import check_known, read_toml, typed_field
from plant_sim.plant import PlantInputError, output_index

SCHEMA = "eha-calibration"
SCHEMA_VERSION = 1
DEFAULT_CALIBRATION = Path(__file__).parent / "data" / "calibration.toml"
#: normals drawn ahead per generator call: the generator's per-call cost is paid once per
#: this many, the sequence is the one single draws give
NOISE_BLOCK = 1000


class CalibrationError(InputError):
    """The calibration file is invalid; the message names the file and the field."""


@dataclass(frozen=True)
class ChannelCalibration:
    """One ADC channel: volts = zero_v + sensitivity_v_per_unit * value."""
    name: str
    plant_output: str
    unit: str
    sensitivity_v_per_unit: float
    zero_v: float
    noise_sigma: float
    output_min_v: float
    output_max_v: float
    valid_min_count: int
    valid_max_count: int
    stuck_ticks: int
    vref_v: float
    max_count: int

    @property
    def zero_count(self) -> float:
        """The count that reads value 0 (not rounded: the firmware subtracts it in float)."""
        return self.zero_v / self.vref_v * self.max_count

    @property
    def unit_per_count(self) -> float:
        """value = (counts - zero_count) * unit_per_count."""
        return self.vref_v / self.max_count / self.sensitivity_v_per_unit

    @property
    def output_min_count(self) -> float:
        """The sensor's lowest output as a count position (not rounded)."""
        return self.output_min_v / self.vref_v * self.max_count

    @property
    def output_max_count(self) -> float:
        """The sensor's highest output as a count position (not rounded)."""
        return self.output_max_v / self.vref_v * self.max_count

    @property
    def clip_min_count(self) -> int:
        """The count a healthy sensor reads at (and beyond) the low end of its range."""
        return int(np.rint(self.output_min_count))

    @property
    def clip_max_count(self) -> int:
        """The count a healthy sensor reads at (and beyond) the high end of its range."""
        return int(np.rint(self.output_max_count))

    @property
    def full_scale(self) -> tuple[float, float]:
        """The physical range (low, high) the sensor reads without clipping, in `unit`."""
        a = (self.output_min_v - self.zero_v) / self.sensitivity_v_per_unit
        b = (self.output_max_v - self.zero_v) / self.sensitivity_v_per_unit
        return (a, b) if a <= b else (b, a)

    @property
    def quantisation_var(self) -> float:
        """Variance of the rounding error, LSB^2 / 12, in unit^2."""
        return self.unit_per_count ** 2 / 12.0

    def counts(self, value, noise=0.0):
        """Physical value (scalar or array) -> integer counts, with an optional noise term in
        `unit`, limited to the sensor's output range, rounded and saturated to 0..max_count
        like a real converter."""
        ideal = (np.asarray(value, dtype=float) + noise) * (self.sensitivity_v_per_unit / self.vref_v
                                                            * self.max_count) + self.zero_count
        ideal = np.clip(ideal, self.output_min_count, self.output_max_count)
        return np.clip(np.rint(ideal), 0, self.max_count).astype(np.int64)

    def value(self, counts):
        """Counts -> physical value (the inverse the firmware computes, in double here)."""
        return (np.asarray(counts, dtype=float) - self.zero_count) * self.unit_per_count


@dataclass(frozen=True)
class SpeedCalibration:
    """Vehicle-speed input: unsigned integer counts of 1/units_per_m_s m/s."""
    units_per_m_s: int
    max_count: int
    valid_max_m_s: float
    max_step_m_s: float
    noise_sigma_m_s: float

    def counts(self, speed_m_s: float, noise: float = 0.0) -> int:
        return int(min(max(round((speed_m_s + noise) * self.units_per_m_s), 0), self.max_count))


@dataclass(frozen=True)
class Calibration:
    channels: tuple[ChannelCalibration, ...]
    speed: SpeedCalibration
    adc_bits: int
    vref_v: float
    source: str
    hash: str

    def channel(self, name: str) -> ChannelCalibration:
        for ch in self.channels:
            if ch.name == name:
                return ch
        raise KeyError(name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(ch.name for ch in self.channels)


def calibration_hash(data: Mapping[str, Any]) -> str:
    """sha256 (16 hex digits) of the parsed file content, canonical JSON (comments and layout
    do not count)."""
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


_CHANNEL_FIELDS = {
    "name": str, "plant_output": str, "unit": str, "sensitivity_v_per_unit": float, "zero_v": float,
    "noise_sigma": float, "output_min_v": float, "output_max_v": float, "valid_min_count": int,
    "valid_max_count": int, "stuck_ticks": int,
}
_SPEED_FIELDS = {"units_per_m_s": int, "max_count": int, "valid_max_m_s": float, "max_step_m_s": float,
                 "noise_sigma_m_s": float}


def _field(src: str, where: str, table: Mapping[str, Any], key: str, kind: type) -> Any:
    return typed_field(src, where, table, key, kind, CalibrationError)


def _unknown(src: str, where: str, table: Mapping[str, Any], known) -> None:
    check_known(src, where, table, known, CalibrationError)


def calibration_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Calibration:
    if data.get("schema") != SCHEMA:
        raise CalibrationError(f"{source}: schema = {data.get('schema')!r}: expected {SCHEMA!r}")
    if data.get("version") != SCHEMA_VERSION:
        raise CalibrationError(f"{source}: version = {data.get('version')!r}: expected {SCHEMA_VERSION}")
    _unknown(source, "top level", data, ("schema", "version", "adc", "channel", "speed"))
    adc = data.get("adc")
    if not isinstance(adc, Mapping):
        raise CalibrationError(f"{source}: [adc] table is missing")
    _unknown(source, "[adc]", adc, ("bits", "vref_v"))
    bits = _field(source, "[adc]", adc, "bits", int)
    vref = _field(source, "[adc]", adc, "vref_v", float)
    if not 8 <= bits <= 16:
        raise CalibrationError(f"{source}: [adc].bits = {bits}: expected 8 .. 16")
    if not vref > 0:
        raise CalibrationError(f"{source}: [adc].vref_v = {vref}: expected > 0 V")
    max_count = (1 << bits) - 1
    raw_channels = data.get("channel")
    if not isinstance(raw_channels, list) or not raw_channels:
        raise CalibrationError(f"{source}: no [[channel]] tables")
    channels = []
    for i, t in enumerate(raw_channels):
        where = f"[[channel]] #{i + 1}"
        if not isinstance(t, Mapping):
            raise CalibrationError(f"{source}: {where} must be a table")
        _unknown(source, where, t, _CHANNEL_FIELDS)
        vals = {k: _field(source, where, t, k, kind) for k, kind in _CHANNEL_FIELDS.items()}
        where = f"{where} ({vals['name']})"
        if vals["sensitivity_v_per_unit"] == 0:
            raise CalibrationError(f"{source}: {where}.sensitivity_v_per_unit = 0: expected non-zero")
        if not 0 <= vals["zero_v"] <= vref:
            raise CalibrationError(f"{source}: {where}.zero_v = {vals['zero_v']}: expected 0 .. {vref} V")
        if vals["noise_sigma"] < 0:
            raise CalibrationError(f"{source}: {where}.noise_sigma = {vals['noise_sigma']}: expected >= 0")
        if not 0 <= vals["valid_min_count"] < vals["valid_max_count"] <= max_count:
            raise CalibrationError(f"{source}: {where} valid band {vals['valid_min_count']} .. "
                                   f"{vals['valid_max_count']}: expected 0 <= min < max <= {max_count}")
        if not 0 <= vals["output_min_v"] < vals["output_max_v"] <= vref:
            raise CalibrationError(f"{source}: {where} output range {vals['output_min_v']} .. "
                                   f"{vals['output_max_v']} V: expected 0 <= min < max <= {vref} V")
        if not vals["output_min_v"] <= vals["zero_v"] <= vals["output_max_v"]:
            raise CalibrationError(f"{source}: {where}.zero_v = {vals['zero_v']}: expected inside the output "
                                   f"range {vals['output_min_v']} .. {vals['output_max_v']} V")
        lo_fs = int(np.rint(vals["output_min_v"] / vref * max_count))
        hi_fs = int(np.rint(vals["output_max_v"] / vref * max_count))
        if not (vals["valid_min_count"] <= lo_fs and hi_fs <= vals["valid_max_count"]):
            raise CalibrationError(f"{source}: {where} full-scale counts {lo_fs} .. {hi_fs} outside the valid band "
                                   f"{vals['valid_min_count']} .. {vals['valid_max_count']}: a clipped reading "
                                   f"must lie inside the band, so it is not taken for a wiring fault")
        if vals["stuck_ticks"] < 0:
            raise CalibrationError(f"{source}: {where}.stuck_ticks = {vals['stuck_ticks']}: expected >= 0")
        channels.append(ChannelCalibration(vref_v=vref, max_count=max_count, **vals))
    names = [c.name for c in channels]
    if len(set(names)) != len(names):
        raise CalibrationError(f"{source}: duplicate channel names in {names}")
    sp = data.get("speed")
    if not isinstance(sp, Mapping):
        raise CalibrationError(f"{source}: [speed] table is missing")
    _unknown(source, "[speed]", sp, _SPEED_FIELDS)
    svals = {k: _field(source, "[speed]", sp, k, kind) for k, kind in _SPEED_FIELDS.items()}
    if svals["units_per_m_s"] <= 0 or svals["max_count"] <= 0:
        raise CalibrationError(f"{source}: [speed] units_per_m_s and max_count must be > 0")
    if not 0 < svals["valid_max_m_s"] * svals["units_per_m_s"] <= svals["max_count"]:
        raise CalibrationError(f"{source}: [speed].valid_max_m_s = {svals['valid_max_m_s']}: expected > 0 "
                               f"and representable in max_count")
    if svals["max_step_m_s"] <= 0 or svals["noise_sigma_m_s"] < 0:
        raise CalibrationError(f"{source}: [speed] max_step_m_s must be > 0 and noise_sigma_m_s >= 0")
    return Calibration(tuple(channels), SpeedCalibration(**svals), bits, vref, source, calibration_hash(data))


def load_calibration(path: str | Path | None = None) -> Calibration:
    p = Path(path) if path is not None else DEFAULT_CALIBRATION
    return calibration_from_dict(read_toml(p, CalibrationError, "calibration file"), source=str(p))


class SensorModel:
    """Physical plant outputs -> the raw ADC counts and speed input the DSP reads.

    Noise is white and Gaussian per channel (calibration noise_sigma), drawn from a seeded
    generator so a run is reproducible."""

    def __init__(self, calibration: Calibration | None = None, seed: int = 0) -> None:
        self.calibration = calibration if calibration is not None else load_calibration()
        self._rng = np.random.default_rng(seed)
        ch = self.calibration.channels
        self._fields = tuple(c.plant_output for c in ch)
        self._scale = np.array([c.sensitivity_v_per_unit / c.vref_v * c.max_count for c in ch])
        self._zero = np.array([c.zero_count for c in ch])
        self._sigma = np.array([c.noise_sigma for c in ch])
        self._max = np.array([c.max_count for c in ch], dtype=float)
        self._out_lo = np.array([c.output_min_count for c in ch])
        self._out_hi = np.array([c.output_max_count for c in ch])
        # the same numbers as Python floats: per-sample work on 5 channels is cheaper in plain
        # float arithmetic than in numpy calls, and IEEE double gives the same bits either way
        self._per_channel = tuple(zip(self._sigma.tolist(), self._scale.tolist(), self._zero.tolist(),
                                      self._out_lo.tolist(), self._out_hi.tolist()))
        self._get_fields = _tuple_getter(operator.attrgetter, self._fields)
        self._pick_values = None                  # over ScalarPlant.output_values, on first use
        self._noise: list[float] = []
        self._noise_pos = 0

    def _refill(self, n: int) -> None:
        """Keep the normals not handed out yet, append a block of at least n, restart at 0.
        A block of standard_normal(k) is the same sequence as k single draws (the generator
        fills arrays one normal after the other; tests/plant_sim/test_plant_fast.py checks)."""
        self._noise = self._noise[self._noise_pos:] + self._rng.standard_normal(max(NOISE_BLOCK, n)).tolist()
        self._noise_pos = 0

    def _normals(self, n: int) -> list[float]:
        """The generator's next n standard normals."""
        if self._noise_pos + n > len(self._noise):
            self._refill(n)
        pos = self._noise_pos
        self._noise_pos = pos + n
        return self._noise[pos:pos + n]

    def adc_counts_from_values(self, values: Sequence[float]) -> list[int]:
        """Values in channel order -> counts (noise, the sensor's output range, quantisation).

        counts = rint(clip((value + sigma * noise) * scale + zero, out_lo, out_hi)): round()
        is rint's round-half-even; the output range lies inside 0..max, so the converter's own
        saturation never acts on a healthy sensor; +-inf clip like any value, NaN raises
        ValueError as int(nan) does."""
        per_channel = self._per_channel
        n_ch = len(per_channel)
        # _normals(n_ch) inlined (this runs once per plant period)
        if self._noise_pos + n_ch > len(self._noise):
            self._refill(n_ch)
        k = self._noise_pos
        self._noise_pos = k + n_ch
        noise = self._noise
        if len(values) != n_ch:
            raise ValueError(f"adc_counts_from_values: {len(values)} values for {n_ch} channels "
                             f"({', '.join(self.calibration.names)})")
        out = [0] * n_ch
        j = 0
        for sigma, scale, zero, lo, hi in per_channel:
            x = (float(values[j]) + sigma * noise[k]) * scale + zero
            out[j] = round(hi if x >= hi else lo if x <= lo else x)
            j += 1
            k += 1
        return out

    def adc_counts(self, outputs: Any) -> list[int]:
        """A PlantOutputs (any object with the calibration's plant_output attributes) -> counts."""
        return self.adc_counts_from_values(self._get_fields(outputs))

    def adc_counts_of(self, plant: Any) -> list[int]:
        """adc_counts(plant.outputs) for a ScalarPlant (anything with `output_values` in
        plant_sim.plant.OUTPUT_FIELDS order) without building its PlantOutputs."""
        pick = self._pick_values
        if pick is None:
            try:
                index = output_index(self._fields)
            except PlantInputError as exc:
                raise CalibrationError(f"{self.calibration.source}: a channel's plant_output is not a plant "
                                       f"output: {exc}") from None
            pick = self._pick_values = _tuple_getter(operator.itemgetter, index)
        return self.adc_counts_from_values(pick(plant.output_values))

    def speed_count(self, speed_m_s: float) -> int:
        sp = self.calibration.speed
        noise = sp.noise_sigma_m_s * self._normals(1)[0] if sp.noise_sigma_m_s > 0 else 0.0
        return sp.counts(speed_m_s, noise)


def _tuple_getter(getter, keys):
    """operator.attrgetter / itemgetter of keys that returns a tuple also for one key."""
    if len(keys) == 1:
        one = getter(keys[0])
        return lambda obj: (one(obj),)
    return getter(*keys)
