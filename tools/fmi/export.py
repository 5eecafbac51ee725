"""`eha export-fmu plant`: our plant as an FMI 2.0 co-simulation FMU (docs/fmi.md).

Route: pythonfmu (FMI 2.0). The plant is Python (plant_sim); pythonfmu packs a Python model
behind a prebuilt FMI 2.0 binary (binaries/linux64, win64) that runs it in the host's Python,
so the FMU steps the very code the plant process runs: the round trip through `--plant-fmu`
gives the native truth file bit for bit. FMI 2.0 rather than 3.0 (pythonfmu3) because 2.0 is
what every importing tool of the field takes (dSPACE VEOS, NI VeriStand, Vector SIL Kit, Simulink,
Dymola, OMSimulator), and nothing here needs 3.0's arrays, clocks or event mode.

What goes into the FMU: the slave (tools/fmi/eha_plant.py), plant_sim and eha_common as
source in resources/, the parameter set as resources/eha_plant_params.json (and each of its
fields as an FMU parameter), pythonfmu's own Python side. What the importing host needs: a
CPython 3 (3.11 is what this project tests; the binary loads the first libpython3 it finds
when the host is not Python) with numpy and scipy importable; no eha-hil install.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from eha_common.errors import InputError
from hil.wire.protocol import CONTROL_PERIOD_S
from plant_sim.params import ParamSet

HERE = Path(__file__).parent
SLAVE = HERE / "eha_plant.py"
PARAMS_FILE = "eha_plant_params.json"
REPO_PACKAGES = ("plant_sim", "eha_common")


def export_plant_fmu(params: ParamSet, out: Path, substeps: int) -> Path:
    """Build the plant FMU at `out` (a .fmu path) and return it."""
    from pythonfmu import FmuBuilder

    import eha_common
    import plant_sim
    out = Path(out)
    if out.suffix != ".fmu":
        raise InputError(f"--out {out}: expected a file name ending in .fmu")
    if out.is_dir():
        raise InputError(f"--out {out}: is a directory")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="eha-export-fmu-") as tmp:
        tmp = Path(tmp)
        (tmp / PARAMS_FILE).write_text(json.dumps({
            "params": params.to_dict(), "params_name": params.name, "params_hash": params.hash,
            "control_period_s": CONTROL_PERIOD_S, "substeps": substeps,
            "passive_resistance_ohm": params.generator.passive_resistance_ohm}, indent=1, sort_keys=True),
            encoding="utf-8")
        files = [tmp / PARAMS_FILE]
        for pkg in (plant_sim, eha_common):
            src = Path(pkg.__file__).parent
            dst = tmp / src.name
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
            files.append(dst)
        script = tmp / SLAVE.name
        shutil.copy2(SLAVE, script)
        built = FmuBuilder.build_FMU(script, dest=out, project_files=files,
                                     needsExecutionTool="true", canHandleVariableCommunicationStepSize="false")
    return Path(built)
