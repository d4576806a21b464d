"""Every command is documented: in the README's command table, and in its own --help."""

from __future__ import annotations

import re
from pathlib import Path

import click
import pytest

from gprwarn.cli import COMMANDS, main

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()


def _command(name: str) -> click.Command:
    command = main.get_command(click.Context(main), name)
    assert command is not None, f"{name}: {COMMANDS[name]} does not import"
    return command


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_is_in_the_readme_table(name):
    assert re.search(rf"^\| `gprwarn {name}\b", README, re.M) or re.search(
        rf"^\|[^\n]*`gprwarn {name}\b", README, re.M
    ), f"README's command table has no row for gprwarn {name}"


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_and_option_has_help(name):
    command = _command(name)
    assert command.help, f"gprwarn {name} has no help text"
    missing = [p.opts[-1] for p in command.params if isinstance(p, click.Option) and not p.help]
    assert not missing, f"gprwarn {name}: options without help: {missing}"
