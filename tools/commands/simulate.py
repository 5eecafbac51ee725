"""`eha simulate`: one batch-simulator run of one parameter set on an ISO 8608 road with one of
the ideal controllers; prints the metrics and writes them as JSON.

    eha simulate --road C --speed 20 --duration 10 --params paper_table1 --policy passive --json OUT

JSON: {"sigma_a", "sigma_fd", "sigma_preg", "eta", "xi", "g3_margin_n", "config": {...}};
eta is the paper's eq (22) definition (plant_sim.metrics). Policies that need the LQR gain get
it from tools.firmware.design.lqr_gain (the paper's weights) for the set's quarter car.
"""

from __future__ import annotations

import argparse
import json
import math

from eha_common.errors import InputError
from eha_common.fileio import write_json_atomic
from plant_sim.batch import POLICIES, simulate_batch
from plant_sim.eha import SimulationDiverged
from plant_sim.params import load_params
from plant_sim.road import iso8608_road


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--road", default="C", help="ISO 8608 class A..H (default C)")
    parser.add_argument("--speed", type=float, default=20.0, help="vehicle speed, m/s (default 20)")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated time, s (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="road seed (default 0)")
    parser.add_argument("--params", default="paper_table1",
                        help="shipped parameter set name or a TOML path (default paper_table1)")
    parser.add_argument("--policy", default="passive", choices=POLICIES)
    parser.add_argument("--resistance", type=float, default=None,
                        help="fixed digipot resistance for --policy passive, ohm "
                             "(default: the set's passive_resistance_ohm)")
    parser.add_argument("--dt", type=float, default=1e-3, help="simulation/control step, s (default 1e-3)")
    parser.add_argument("--json", dest="json_out", default=None, help="write the metrics here")


def run(args: argparse.Namespace) -> int:
    if args.resistance is not None and args.policy != "passive":
        raise InputError(f"--resistance is only for --policy passive, not {args.policy!r}")
    params = load_params(args.params)
    road = iso8608_road(args.road, args.speed, args.duration, args.dt, args.seed)
    gain = None
    if args.policy != "passive":
        # python-control takes seconds to import; only the LQR policies need it
        from tools.firmware.design import PAPER_WEIGHTS, lqr_gain
        gain = lqr_gain(params.quarter_car, PAPER_WEIGHTS)
    res = simulate_batch([params], road, policy=args.policy, lqr_gain=gain,
                         resistance_ohm=args.resistance, dt_s=args.dt)
    if not math.isnan(res.diverged_at_s[0]):
        raise SimulationDiverged(f"{params.source}: the simulation diverged at t = {res.diverged_at_s[0]:.3f} s "
                                 f"(eha.form = {params.eha.form!r}, road {road.road_class} at {road.speed_m_s:g} m/s)")
    metrics = res.metrics(0)
    out: dict = {k: (v if math.isfinite(v) else None) for k, v in metrics.items()}
    out["config"] = {
        "params": params.name, "params_hash": params.hash, "params_source": params.source,
        "road": road.road_class, "speed_m_s": road.speed_m_s, "duration_s": road.duration_s,
        "seed": road.seed, "policy": args.policy, "dt_s": args.dt, "road_convention": road.convention,
        "resistance_ohm": (args.resistance if args.resistance is not None
                           else params.generator.passive_resistance_ohm) if args.policy == "passive" else None,
        "lqr_gain": None if gain is None else [float(x) for x in gain],
        "eha_form": params.eha.form, "discharge_topology": params.storage.discharge_topology,
    }
    if args.json_out:
        write_json_atomic(args.json_out, out)
    print(json.dumps(out, indent=2, sort_keys=True))
    return 0
