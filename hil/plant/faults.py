"""Plant-side faults of the plant process, switched on from its command line
(`python -m hil.plant_server ... --fault NAME@START[-END]`, repeatable; the syntax is
hil.wire.protocol's; START and END are plant step indices, END exclusive, no END = until the
run ends). `sensor_filter(step, counts, speed)` plugs into `PlantServer(sensor_filter=...)`
(`lift_of`, when set, gives the plant's terminal voltage less its bank voltage at the step);
`line_noise(step)` gives raw bytes the server writes onto the line before the step's frames:

| NAME | effect from step START |
| --- | --- |
| `frozen_sensor` | every ADC channel holds the counts it had at START - 1 (a hung sensor |
| | front end: from START on no new conversion) |
| `adc_range` | the sprung accelerometer reads full scale, 4095 counts (an open input) |
| `invalid_speed` | the speed input reads 70.00 m/s (7000 counts), above the firmware's valid maximum |
| `overvoltage` | the supercap channel reads a bank at 10.6 V: the count the calibration gives for 10.6 V |
| | plus the step's ESR lift (a charge pulse lifts the terminal of an over-voltage bank too) |
| `serial_garbage` | 9 bytes of line noise (no 0x00, seeded) ahead of every frame of the step: |
| | each fails its COBS/CRC-16 check and is discarded by the receiver |

A `plant process killed` fault needs no hook: the driver kills the process it started, by its
pid. The controller side's wire faults are hil.controller.faults.
"""

from __future__ import annotations

import random

from hil.wire.protocol import PlantFaultSpec
from plant_sim.sensors import load_calibration

INVALID_SPEED_COUNT = 7000  # 70 m/s, firmware valid maximum is 60 m/s (SPEED_VALID_MAX_COUNT 6000)
OVERVOLTAGE_V = 10.6  # above the firmware's 10.5 V cut, below the bank's 10.8 V absolute max
OPEN_INPUT_COUNT = 4095
GARBAGE_BYTES = 9


class PlantFaults:
    """The plant-side faults of one run (several may overlap)."""

    def __init__(self, specs: list[PlantFaultSpec], seed: int = 0) -> None:
        self.specs = tuple(specs)
        self._frozen: dict[PlantFaultSpec, list[int]] = {}
        self._previous: list[int] | None = None
        self._rng = random.Random(seed)
        cal = load_calibration()
        self._supercap = cal.channel("supercap_v")
        self.overvoltage_count = int(self._supercap.counts(OVERVOLTAGE_V))
        self.applied_steps = 0
        #: () -> the plant's ESR lift now (terminal less bank voltage), V; None: 0
        self.lift_of = None

    def sensor_filter(self, step: int, counts: list, speed: int) -> tuple[list, int]:
        # the sensor model's counts of the step before (a converter that hangs at step S
        # delivers again what it converted last, at S - 1)
        previous, self._previous = self._previous, list(counts)
        hit = False
        for spec in self.specs:
            if not spec.active(step):
                continue
            name = spec.name
            if name == "frozen_sensor":
                counts = list(self._frozen.setdefault(spec, list(previous if previous is not None else counts)))
            elif name == "adc_range":
                counts = list(counts)
                counts[0] = OPEN_INPUT_COUNT
            elif name == "invalid_speed":
                speed = INVALID_SPEED_COUNT
            elif name == "overvoltage":
                counts = list(counts)
                lift_v = self.lift_of() if self.lift_of is not None else 0.0
                counts[3] = int(self._supercap.counts(OVERVOLTAGE_V + lift_v)) if lift_v else self.overvoltage_count
            else:
                continue
            hit = True
        if hit:
            self.applied_steps += 1
        return counts, speed

    def line_noise(self, step: int) -> bytes:
        for spec in self.specs:
            if spec.name == "serial_garbage" and spec.active(step):
                # no 0x00 (it would end the garbage as a frame of its own): the garbage runs
                # into the next real frame, whose COBS/CRC-16 check then fails
                self.applied_steps += 1
                return bytes(self._rng.randrange(1, 256) for _ in range(GARBAGE_BYTES))
        return b""
