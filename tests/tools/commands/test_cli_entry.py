"""The `eha` entry point: every command is registered, imports, and answers --help."""

import subprocess
import sys

import pytest

from tools.cli import COMMANDS, main


def test_top_level_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_each_command_answers_help(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    assert "usage: eha " + name in capsys.readouterr().out


def test_unknown_command_exits_2():
    r = subprocess.run([sys.executable, "-m", "tools.cli", "no-such-command"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert "invalid choice" in r.stderr and len(r.stderr.strip().splitlines()) == 1
