"""`eha cosim --firmware-fmu FW.fmu --plant-fmu PLANT.fmu --out DIR [--duration S] [--seed N]
[--params NAME|PATH] [--supercap-initial-v V] [--policy lqg|paper_rule|passive] [--fmu-map MAP.toml]`:
a pure FMI co-simulation of the firmware FMU and a plant FMU with our master (tools.fmi.cosim,
docs/fmi.md). Writes DIR/plant_truth.csv (the plant process's layout) and DIR/commands.csv (the
firmware's digipot code, gates and fault word per tick)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from eha_common.errors import InputError
from hil.controller.session import FIRMWARE_POLICIES
from plant_sim.params import load_params


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--firmware-fmu", required=True, metavar="FW.fmu", help="`eha export-fmu firmware`'s FMU")
    parser.add_argument("--plant-fmu", required=True, metavar="PLANT.fmu", help="a plant FMU (docs/fmi.md)")
    parser.add_argument("--fmu-map", default=None, metavar="MAP.toml", help="the plant FMU's mapping file")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s (default 10)")
    parser.add_argument("--seed", type=int, default=1, help="road and sensor-noise seed (default 1)")
    parser.add_argument("--params", default="paper_table1", help="the plant's parameter set (default paper_table1)")
    parser.add_argument("--road", default="C", help="ISO 8608 road class A..E (default C)")
    parser.add_argument("--speed", type=float, default=20.0, help="vehicle speed, m/s (default 20)")
    parser.add_argument("--supercap-initial-v", type=float, default=None, help="the bank's voltage at start, V")
    parser.add_argument("--policy", choices=tuple(FIRMWARE_POLICIES), default="lqg", help="the firmware's policy")


def run(args: argparse.Namespace) -> int:
    from hil.plant.fmu import end_process
    from tools.fmi.cosim import Cosim, run_cosim, write_cosim
    if not math.isfinite(args.duration) or not 0.001 <= args.duration <= 600:
        raise InputError(f"--duration {args.duration}: expected 0.001..600 s")
    ticks = int(round(args.duration * 1000))
    c = Cosim(Path(args.firmware_fmu), Path(args.plant_fmu), load_params(args.params), ticks, seed=args.seed,
              road=args.road, speed_m_s=args.speed, supercap_initial_v=args.supercap_initial_v,
              policy=FIRMWARE_POLICIES[args.policy], fmu_map=Path(args.fmu_map) if args.fmu_map else None)
    t0 = time.perf_counter()
    try:
        result = run_cosim(c)
        paths = write_cosim(result, Path(args.out))
    except InputError as exc:   # after an FMU's library was loaded: ended here, as the command line would
        print(f"eha cosim: error: {exc}", file=sys.stderr)
        end_process(2)
    codes = {code for code, _, _ in result["commands"]}
    print(f"eha cosim: {ticks} ticks in {time.perf_counter() - t0:.1f} s, {len(codes)} distinct digipot codes, "
          f"fault word at the end {result['faults'][-1]:#06x}; wrote {paths['truth']} and {paths['commands']}")
    end_process(0)   # hil.plant.fmu.end_process says why the process ends there
