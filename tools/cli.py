"""The `eha` command line: one entry point, one module per command.

Each command module exposes `add_arguments(parser)` and `run(args) -> int`. Any
eha_common.errors.InputError (bad file, field, frame, flag) becomes a one-line message on
stderr and exit code 2; success is 0 (docs/architecture.md#commands-and-exit-codes)."""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import NoReturn

from eha_common.errors import InputError

# command -> (module, one-line help). Modules are imported only when their command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("tools.commands.simulate", "one batch-simulator run; prints and writes the metrics"),
    "demo": ("tools.commands.demo", "the main job: plant process + lockstep session over the wire + report"),
    "export": ("tools.commands.export", "C header(s) and golden vectors for the firmware"),
    "export-fmu": ("tools.commands.export_fmu", "our plant as an FMI 2.0 co-simulation FMU (docs/fmi.md)"),
    "cosim": ("tools.commands.cosim", "FMI co-simulation of the firmware FMU and a plant FMU (docs/fmi.md)"),
    "gains": ("tools.commands.gains", "design the LQG gain table and regenerate firmware_py constants"),
    "faults": ("tools.commands.faults", "the fault-injection matrix over the wire"),
    "rig": ("tools.commands.rig", "real-time session against a bench rig through any python-can interface"),
    "log2csv": ("tools.commands.log2csv", "convert a BLF/ASC session log to the force-test CSV format"),
    "log2mf4": ("tools.commands.log2mf4", "convert a BLF/ASC log to MF4 with the decoded signals as channels"),
    "log-recover": ("tools.commands.log_recover", "a complete log from one a killed session left behind"),
    "replay": ("tools.commands.replay", "a logged session's sensor frames through a firmware build, commands compared"),
    "identify": ("tools.commands.identify", "RLS identification from a force-test file"),
    "calibrate": ("tools.commands.calibrate", "fit the paper's undocumented values to Table 2"),
    "reproduce": ("tools.commands.reproduce", "the paper's Table 2 and bench test side by side with ours"),
    "sensitivity": ("tools.commands.sensitivity", "A, q, ke swept over +-20 % (paper Figures 6-8)"),
    "optimize": ("tools.commands.optimize", "GA (paper eq 30) and NSGA-II Pareto front with pymoo"),
    "discrepancy": ("tools.commands.discrepancy", "find, name and add the effect the model is missing"),
    "tune": ("tools.commands.tune", "the tuning study: passive curve beside the LQG front on paired roads"),
    "campaign": ("tools.commands.campaign", "a matrix of closed-loop scenarios, each checked against the invariants"),
    "a2l": ("tools.commands.a2l", "the A2L of the XCP slave (measurements, calibration data, XCP IF_DATA)"),
}


class _Parser(argparse.ArgumentParser):
    """argparse exits 2 on bad flags already; keep its message to one line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


class _Version(argparse.Action):
    """`eha --version`: the package, the DBC and the firmware build, computed only when asked
    (the DBC and the firmware are not loaded for any other command's start-up)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from importlib.metadata import version

        from hil.controller.session import firmware_identity
        from hil.wire.codec import FrameCodec

        codec, fw = FrameCodec(), firmware_identity()
        print(f"eha-hil {version('eha-hil')}\n"
              f"DBC {codec.dbc_path.name} {codec.dbc_hash}\n"
              f"firmware {fw['build']} build {fw['build_id']} (params {fw['params_hash']}, "
              f"calibration {fw['calibration_hash']}, design {fw['design_hash']})")
        parser.exit(0)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = _Parser(prog="eha", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action=_Version, help="the package version, DBC hash and firmware build")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module_name, help_text) in COMMANDS.items():
        # argparse %-formats help strings; "+-20 %" must not be read as a directive
        escaped = help_text.replace("%", "%%")
        p = sub.add_parser(name, help=escaped, description=escaped)
        if only is None or name == only:
            importlib.import_module(module_name).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(only=first if first in COMMANDS else None)
    args = parser.parse_args(argv)
    module = importlib.import_module(COMMANDS[args.command][0])
    try:
        return int(module.run(args) or 0)
    except InputError as exc:
        print(f"eha {args.command}: error: {exc}", file=sys.stderr)
        return 2


def command_main(name: str, prog: str, argv: list[str] | None = None) -> int:
    """One command under a program name of its own (`python -m tools.discrepancy` is `eha
    discrepancy`): the command's parser and code, the same error boundary."""
    module = importlib.import_module(COMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=prog, description=module.__doc__.splitlines()[0])
    module.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return int(module.run(args) or 0)
    except InputError as exc:
        print(f"eha {name}: error: {exc}", file=sys.stderr)
        return 2


def entry() -> NoReturn:
    """The `eha` program (its console script and `python -m tools.cli`): main(), then the end of
    the process. A command that loaded an FMU's library here (a campaign checks its plant FMU by
    opening it) ends through hil.plant.fmu.end_process, whose docstring says why; main() itself
    returns, for callers that run a command inside their own process."""
    code = main()
    fmu = sys.modules.get("hil.plant.fmu")
    if fmu is not None:
        fmu.end_process(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
