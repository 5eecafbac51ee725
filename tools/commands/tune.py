"""`eha tune`: the tuning study of the semi-active law (tools.tune.study, docs/tuning.md): the
passive curve over the digipot range beside the front of the firmware's LQG over its design
inputs, on paired class C roads; prints the three modes against passive and writes the result
(--json) and the picture (--plot). `make tune` runs it with the committed outputs' paths."""

from __future__ import annotations

import argparse
import sys

from eha_common.fileio import write_json_atomic
from tools.cliargs import add_executor_arguments, check_executor_args, executor_from_args, positive_float


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    from tools.tune.study import StudySpec

    d = StudySpec()
    p.add_argument("--params", default=d.params, help=f"parameter set of the plant (default {d.params})")
    p.add_argument("--speeds", type=_floats, default=d.speeds_m_s, metavar="U,U,..",
                   help="vehicle speeds, m/s (default 10,20,30)")
    p.add_argument("--front-speed", type=positive_float, default=d.front_speed_m_s, metavar="U",
                   help="the speed of the design grid and of the goals (default 20 m/s)")
    p.add_argument("--seeds", type=_ints, default=d.seeds, metavar="S,S,..", help="road seeds (default 0,1,2)")
    p.add_argument("--duration", type=positive_float, default=d.duration_s, metavar="S",
                   help=f"seconds per road (default {d.duration_s:g})")
    p.add_argument("--curve-step", type=int, default=d.curve_step, metavar="N",
                   help=f"every N-th digipot code on the passive curve (default {d.curve_step}; the last code always)")
    for name, label in (("q_acc", "q1 on x2''"), ("q_deflection", "q2 on x2-x1"), ("q_tyre", "q3 on the tyre term"),
                        ("r_force", "r on F^2")):
        flag = "--" + name.replace("_", "-") + "-factors"
        default = getattr(d, f"{name}_factors")
        p.add_argument(flag, type=_floats, default=default, metavar="F,F,..",
                       help=f"factors on the paper's {label} (default {','.join(f'{x:g}' for x in default)})")
    p.add_argument("--other-speed-designs", type=int, default=d.other_speed_designs, metavar="N",
                   help=f"designs run at the other speeds: the modes, then the front (default {d.other_speed_designs})")
    p.add_argument("--json", metavar="OUT", help="write the result here (make tune: tools/data/tune.json)")
    p.add_argument("--plot", metavar="PNG", help="write the picture here (make tune: docs/tuning/front.png)")
    add_executor_arguments(p)


def run(args: argparse.Namespace) -> int:
    from tools.tune.figures import report_text, write_figure
    from tools.tune.study import StudySpec, run_study

    check_executor_args(args)
    spec = StudySpec(params=args.params, speeds_m_s=tuple(args.speeds), front_speed_m_s=args.front_speed,
                     seeds=tuple(args.seeds), duration_s=args.duration, curve_step=args.curve_step,
                     q_acc_factors=args.q_acc_factors, q_deflection_factors=args.q_deflection_factors,
                     q_tyre_factors=args.q_tyre_factors, r_force_factors=args.r_force_factors,
                     other_speed_designs=args.other_speed_designs)
    spec.check()

    def log(m: str) -> None:
        print(f"[tune] {m}", file=sys.stderr, flush=True)

    with executor_from_args(args) as ex:
        log(f"running on {ex.describe()}")
        result = run_study(spec, ex.map_calls, progress=log)
        result["config"]["executor"] = ex.describe()
    print(report_text(result))
    if args.json:
        write_json_atomic(args.json, result)
    if args.plot:
        write_figure(result, args.plot)
    return 0
