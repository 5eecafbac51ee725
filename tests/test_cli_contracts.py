"""Every command line is a recorded contract (tests/snapshots/cli/): the commands, and for each
its flags and positionals with their choices, defaults, types, metavars, nargs, required-ness
and help strings, its argument groups and mutually exclusive groups, as argparse holds them.
A flag that disappears or changes its meaning breaks users' scripts; a new one is recorded on
purpose (EHA_UPDATE_SNAPSHOTS=1). What is compared is the parser, not argparse's layout of
--help, which differs between Python versions: the contract holds on every Python that
requires-python admits."""

from __future__ import annotations

import argparse
import contextlib
import difflib
import importlib
import io
import json
import os
from pathlib import Path

import pytest
from contract_snapshots import SNAPSHOTS

from tools.cli import COMMANDS

SNAPSHOTS_DIR = SNAPSHOTS / "cli"
# (snapshot name, module whose main(argv) is the entry point, argv that asks for its help)
ENTRY_POINTS = [(f"eha-{name}", "tools.cli", [name, "--help"]) for name in COMMANDS] + [
    ("eha", "tools.cli", ["--help"]),
    ("hil.plant_server", "hil.plant_server", ["--help"]),
    ("hil.plant_server-bench", "hil.plant_server", ["--mode", "bench", "--help"]),
    ("hil.busload", "hil.busload", ["--help"]),
    ("hil.throughput", "hil.throughput", ["--help"]),
    ("tools.discrepancy", "tools.discrepancy.__main__", ["--help"]),
]


# a default inside the checkout (`eha gains --out`) is recorded relative to it: the contract is
# the same in every clone, wherever it stands
CHECKOUT = str(Path(__file__).resolve().parents[1])


def _value(v):
    """A default, const or choice as JSON: JSON's own types as they are (a path inside the
    checkout as <checkout>/...), sequences as lists, anything else by its str (a Path, an enum)."""
    if isinstance(v, str):
        return v.replace(CHECKOUT, "<checkout>")
    if v is None or isinstance(v, (bool, int, float)):
        return v
    if isinstance(v, (list, tuple)):
        return [_value(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _value(x) for k, x in v.items()}
    return {"str": str(v).replace(CHECKOUT, "<checkout>"), "class": type(v).__name__}


def _kind(action: argparse.Action) -> str:
    """store, store_true, append, help, parsers, ... from the action's class (_StoreTrueAction
    -> store_true); a project's own Action subclass by its name."""
    name = type(action).__name__
    if name.startswith("_") and name.endswith("Action"):
        core = name[1:-len("Action")]
        return "".join("_" + c.lower() if c.isupper() else c for c in core).lstrip("_")
    return name


def _type_name(t) -> str | None:
    if t is None:
        return None
    return getattr(t, "__name__", type(t).__name__)


def _action(action: argparse.Action) -> dict:
    out = {"flags": list(action.option_strings), "dest": action.dest, "kind": _kind(action),
           "nargs": action.nargs, "const": _value(action.const), "default": _value(action.default),
           "type": _type_name(action.type), "choices": None, "required": action.required,
           "help": action.help, "metavar": _value(action.metavar)}
    if isinstance(action, argparse._SubParsersAction):
        # the commands and their one-line help; each command's own parser has its own snapshot
        helps = {a.dest: a.help for a in action._choices_actions}
        out["choices"] = [{"command": name, "help": helps.get(name)} for name in action.choices]
    elif action.choices is not None:
        out["choices"] = _value(list(action.choices))
    return out


def contract(parser: argparse.ArgumentParser) -> dict:
    """What a user relies on in `parser`, walked from argparse's own records of it."""
    default_groups = (parser._positionals, parser._optionals)   # their titles are argparse's wording
    return {
        "prog": parser.prog, "usage": parser.usage, "description": parser.description, "epilog": parser.epilog,
        "arguments": [_action(a) for a in parser._actions],
        "groups": [{"title": g.title, "description": g.description, "dests": [a.dest for a in g._group_actions]}
                   for g in parser._action_groups if g not in default_groups],
        "mutually_exclusive": [{"required": g.required, "dests": [a.dest for a in g._group_actions]}
                               for g in parser._mutually_exclusive_groups],
    }


def parser_asked_for_help(module: str, argv: list[str], monkeypatch) -> argparse.ArgumentParser:
    """The parser (or sub-parser) that answers `argv` with its help, as the entry point builds it."""
    seen: list[argparse.ArgumentParser] = []
    monkeypatch.setattr(argparse.ArgumentParser, "print_help", lambda self, file=None: seen.append(self))
    with contextlib.redirect_stdout(io.StringIO()), pytest.raises(SystemExit) as exc:
        importlib.import_module(module).main(argv)
    assert exc.value.code == 0 and len(seen) == 1, (exc.value.code, seen)
    return seen[0]


def contract_text(c: dict) -> str:
    """The contract as JSON with one argument a line, so a change shows as the flag it is."""
    lines = ["{"]
    for key, value in c.items():
        if key == "arguments":
            items = [f"  {json.dumps(a)}" for a in value]
            lines.append(' "arguments": [\n' + ",\n".join(items) + "\n ],")
        else:
            lines.append(f" {json.dumps(key)}: {json.dumps(value)},")
    lines[-1] = lines[-1].rstrip(",")
    return "\n".join(lines) + "\n}\n"


@pytest.mark.parametrize("name,module,argv", ENTRY_POINTS, ids=[e[0] for e in ENTRY_POINTS])
def test_the_command_line_is_the_recorded_contract(name, module, argv, monkeypatch):
    text = contract_text(contract(parser_asked_for_help(module, argv, monkeypatch)))
    path = SNAPSHOTS_DIR / f"{name}.json"
    if os.environ.get("EHA_UPDATE_SNAPSHOTS") == "1":
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    assert path.exists(), f"{path}: no snapshot (EHA_UPDATE_SNAPSHOTS=1 records one)"
    recorded = path.read_text(encoding="utf-8")
    diff = "".join(difflib.unified_diff(recorded.splitlines(True), text.splitlines(True), str(path), "now", n=2))
    assert recorded == text, f"{path}: the command-line contract changed:\n{diff}"


def test_the_help_a_user_reads_holds_what_the_contract_records(monkeypatch):
    """The walk above is of the parser --help prints: every flag, choice and help string it
    records is in the text a user reads (the layout is argparse's own)."""
    parser = parser_asked_for_help("tools.cli", ["replay", "--help"], monkeypatch)
    monkeypatch.undo()
    monkeypatch.setenv("COLUMNS", "200")
    text = parser.format_help()
    for a in contract(parser)["arguments"]:
        for s in a["flags"] + [a["help"] % {"default": a["default"]} if a["help"] else ""] + (a["choices"] or []):
            assert str(s) in text, (s, text)
