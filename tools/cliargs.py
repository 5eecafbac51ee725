"""The command-line helpers that several commands share (as python-can's can/cli.py holds
add_bus_arguments): where evaluations run (`--scheduler`, `--workers`), Table 2's scenario
flags, positive numbers, and the python-can interface and bit rate of a rig."""

from __future__ import annotations

import argparse
import math

from eha_common.errors import InputError
from tools.executor import POLICIES, SCHEDULER_ADDRESS_RE, DaskExecutor, Executor, ExecutorError, InProcessExecutor


def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("where evaluations run (default: in this process)")
    x = g.add_mutually_exclusive_group()
    x.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="an existing Dask scheduler, e.g. tcp://127.0.0.1:8786")
    x.add_argument("--workers", type=int, metavar="N",
                   help="start a Dask LocalCluster of N worker processes on 127.0.0.1 for this run")


def check_executor_args(args: argparse.Namespace) -> None:
    """The executor flags' own checks, done before any work (and before files are read)."""
    scheduler = getattr(args, "scheduler", None)
    if scheduler is not None:
        m = SCHEDULER_ADDRESS_RE.match(scheduler)
        if not m or not 0 < int(m.group("port")) < 65536:
            raise ExecutorError(f"--scheduler {scheduler!r}: expected tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786")
    workers = getattr(args, "workers", None)
    if workers is not None and workers < 1:
        raise ExecutorError(f"--workers {workers}: expected an integer >= 1")


def executor_from_args(args: argparse.Namespace) -> Executor:
    check_executor_args(args)
    if getattr(args, "scheduler", None):
        return DaskExecutor(address=args.scheduler)
    workers = getattr(args, "workers", None)
    if workers is not None:
        if workers < 1:
            raise ExecutorError(f"--workers {workers}: expected an integer >= 1")
        return DaskExecutor(workers=workers)
    return InProcessExecutor()


def add_simulation_arguments(p: argparse.ArgumentParser, *, duration_s: float = 10.0) -> None:
    """Flags shared by the tools that run Table 2's scenario (C road, 20 m/s)."""
    p.add_argument("--duration", type=positive_float, default=duration_s, metavar="S",
                   help=f"simulated time per evaluation (default {duration_s:g} s, the paper's)")
    p.add_argument("--dt", type=positive_float, default=1e-3, metavar="S", help="time step (default 1e-3 s)")
    p.add_argument("--road-seed", type=int, default=1, help="seed of the ISO 8608 road (default 1)")
    p.add_argument("--policy", choices=POLICIES, default="paper_rule_literal",
                   help="control policy (default: the paper's literal switching rule)")


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


class RigConfigError(InputError):
    pass


def check_interface(name: str) -> str:
    """A python-can interface on the allow-list of local adapters (hil.transport), by name."""
    import can  # only the commands that open a bus pay for python-can

    from hil.transport import LOCAL_INTERFACES, REFUSAL, refused_interface

    known = sorted(set(can.interfaces.VALID_INTERFACES) & LOCAL_INTERFACES)
    if name not in can.interfaces.VALID_INTERFACES:
        raise RigConfigError(f"--interface {name!r}: not a python-can interface; known: {', '.join(known)}")
    if refused_interface(name):
        raise RigConfigError(f"--interface {name!r} is refused: {REFUSAL}; use one of {', '.join(known)}")
    return name


def check_bitrate(bitrate: int, error: type[InputError] = RigConfigError) -> int:
    """A classic CAN bit rate, bit/s."""
    if not 10_000 <= bitrate <= 1_000_000:
        raise error(f"--bitrate {bitrate}: expected 10000..1000000 bit/s (classic CAN)")
    return bitrate


def add_plant_fmu_arguments(parser: argparse.ArgumentParser) -> None:
    """`--plant-fmu FILE.fmu [--fmu-map MAP.toml]`: an FMU as the plant of every session (the
    plant process's own flags, docs/fmi.md)."""
    parser.add_argument("--plant-fmu", default=None, metavar="FILE.fmu",
                        help="a co-simulation FMU (FMI 2.0 / 3.0) as the plant of every session (docs/fmi.md)")
    parser.add_argument("--fmu-map", default=None, metavar="MAP.toml",
                        help="the FMU's coupling and variables (default: its variables by their names)")


def check_plant_fmu_arguments(args: argparse.Namespace, mode: str = "road") -> None:
    """The FMU and its mapping checked here, before any plant process starts (exit 2 naming the
    FMU and the variable)."""
    from hil.plant.fmu import FmuError, open_plant_fmu
    if args.plant_fmu is None:
        if args.fmu_map is not None:
            raise FmuError("--fmu-map: only with --plant-fmu")
        return
    open_plant_fmu(args.plant_fmu, args.fmu_map, mode).close()


def dbc_xcp_can_ids(ids: tuple[int, int] | None) -> tuple[int, int]:
    """XCP on CAN's identifiers for --xcp-can: `ids`, else the DBC's (docs/xcp.md#xcp-on-can);
    InputError when one is a frame of the DBC."""
    from hil.wire.codec import FrameCodec

    return FrameCodec(xcp_can_ids=ids).xcp_can_ids
