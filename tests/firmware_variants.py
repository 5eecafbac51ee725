"""Test-only firmware constants modules: the committed module with one deliberate change, for
the tests that need a firmware which must fail a check."""

from __future__ import annotations

from pathlib import Path

from firmware_py import constants


def deaf_constants(directory: Path) -> Path:
    """The committed constants with the sprung accelerometer's valid band widened to the
    converter's whole range (an open input reads 4095 counts, now inside the band, so
    adc_out_of_range goes undetected); written as directory/deaf_constants.py."""
    from tools.commands.gains import CONSTANTS_FILE

    src = CONSTANTS_FILE.read_text(encoding="utf-8")
    line = next(ln for ln in src.splitlines() if ln.startswith("ADC_VALID_MAX = "))
    deaf = line.replace("(" + line.split("(")[1].split(",")[0], "(4095", 1)
    assert deaf != line and constants.ADC_VALID_MAX[0] < 4095
    module = Path(directory) / "deaf_constants.py"
    module.write_text(src.replace(line, deaf), encoding="utf-8")
    return module
