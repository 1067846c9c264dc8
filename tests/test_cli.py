"""The `mission` dispatcher: usage, unknown commands, and that every registered command imports."""
import importlib
import subprocess
import sys

import pytest

from mission.cli import COMMANDS, main


def test_usage_lists_every_command(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


def test_unknown_command_is_bad_input(capsys):
    assert main(["fly-to-the-moon"]) == 2
    assert "unknown command 'fly-to-the-moon'" in capsys.readouterr().err


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_each_command_module_has_the_interface(name):
    module = importlib.import_module(f"mission.commands.{name}")
    assert callable(module.add_arguments) and callable(module.run)


def test_console_script_runs_as_a_module():
    out = subprocess.run([sys.executable, "-m", "mission", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "usage: mission COMMAND" in out.stdout
