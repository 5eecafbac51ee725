"""`eha export-fmu plant --out FILE.fmu [--params NAME|PATH]`: our plant as an FMI 2.0
co-simulation FMU (tools.fmi.export); `eha export-fmu firmware --out FILE.fmu`: the C99
firmware tick as an FMI 3.0 co-simulation FMU, sources and an x86_64-linux binary
(tools.fmi.firmware_fmu). Each is checked with fmpy's validation before it is reported
written (docs/fmi.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from eha_common.errors import InputError
from plant_sim.params import load_params


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=("plant", "firmware"),
                        help="what to export: plant (the plant process's plant, FMI 2.0) or firmware (the C build's "
                             "tick, FMI 3.0)")
    parser.add_argument("--out", required=True, help="the FMU to write (FILE.fmu)")
    parser.add_argument("--params", default="paper_table1",
                        help="plant: the parameter set whose values the FMU's parameters start at (default "
                             "paper_table1)")
    parser.add_argument("--substeps", type=int, default=None,
                        help="RK4 substeps per step (default: the plant process's for the set)")


def run(args: argparse.Namespace) -> int:
    from fmpy.validation import validate_fmu

    from hil.plant.server import default_substeps
    from tools.fmi.export import export_plant_fmu
    from tools.fmi.firmware_fmu import VARIABLES, export_firmware_fmu
    if args.what == "firmware":
        path = export_firmware_fmu(Path(args.out))
        what = f"FMI 3.0 co-simulation, the C build's tick, {len(VARIABLES)} variables, sources and x86_64-linux"
    else:
        params = load_params(args.params)
        substeps = args.substeps if args.substeps is not None else default_substeps(params)
        if substeps < 1:
            raise InputError(f"--substeps: an integer >= 1 expected, got {substeps}")
        path = export_plant_fmu(params, Path(args.out), substeps)
        what = f"FMI 2.0 co-simulation, parameter set {params.name} ({params.hash}), {substeps} substeps per step"
    problems = validate_fmu(str(path))
    if problems:
        path.unlink(missing_ok=True)
        raise InputError(f"{path}: fmpy's validation refused the FMU: " + "; ".join(problems))
    print(f"wrote {path}: {what}; fmpy validation: no problems")
    return 0
