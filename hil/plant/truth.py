"""The plant's truth file (plant_truth.csv): the physical outputs per step that the wire does
not carry (tyre force, regen power, the bank's own voltage, ...), one row per sensor sample,
written by the plant process (hil.plant.server) and by the co-simulation master of the FMUs
(tools.fmi.cosim); hil.controller.runner.read_truth reads it."""

from __future__ import annotations

import os

from eha_common.fileio import write_text_atomic
from plant_sim.plant import output_index

TRUTH_FIELDS = ("time_s", "sprung_acc_m_s2", "unsprung_acc_m_s2", "suspension_deflection_m",
                "suspension_velocity_m_s", "sprung_velocity_m_s", "unsprung_velocity_m_s", "tyre_deflection_m",
                "tyre_dynamic_force_n", "road_displacement_m", "actuator_force_n", "generator_current_a",
                "generator_emf_v", "regen_power_w", "supercap_voltage_v", "battery_voltage_v", "battery_soc")
# the bank's own (capacitance) voltage, after the PlantOutputs columns (supercap_voltage_v is the
# terminal voltage, with the ESR drop of the step's current)
TRUTH_HEADER = ("step", "digipot_code", "gate_a", "gate_b") + TRUTH_FIELDS + ("supercap_bank_v",)
TRUTH_POS = output_index(TRUTH_FIELDS)   # their indices in PlantOutputs


def write_truth_csv(path: str | os.PathLike[str], rows: list[tuple]) -> None:
    """The plant's physical outputs per step (what the wire does not carry: tyre force, regen
    power, ...), one row per sensor sample, for reports and plots."""
    lines = [",".join(TRUTH_HEADER)]
    # a column no part of the plant fills (an FMU plant's, docs/fmi.md) is an empty cell
    lines += [",".join(repr(v) if isinstance(v, float) else ("" if v is None else str(v)) for v in row)
              for row in rows]
    write_text_atomic(path, "\n".join(lines) + "\n")
