"""The ``gprwarn`` command line: a thin click layer over the library.

Subcommands are imported only when they are invoked, so that ``gprwarn status``
run from cron every few minutes does not pay for scipy, ripser or matplotlib.
Each command lives in the module named in ``COMMANDS``; adding a command means
adding one line here.
"""

from __future__ import annotations

import importlib

import click

from gprwarn import __version__

#: command name -> "module:attribute" of its click command
COMMANDS: dict[str, str] = {
    "validate": "gprwarn.cli.validate:validate",
    "convert": "gprwarn.cli.convert:convert",
    "features": "gprwarn.cli.features:features",
    "ingest": "gprwarn.cli.ingest:ingest",
    "status": "gprwarn.cli.status:status",
    "history": "gprwarn.cli.status:history",
    "export-metrics": "gprwarn.cli.status:export_metrics",
    "forecast": "gprwarn.cli.forecast:forecast",
    "report": "gprwarn.cli.report:report",
    "forget": "gprwarn.cli.store:forget",
    "copy-store": "gprwarn.cli.store:copy_store",
    "site": "gprwarn.cli.store:site",
    "train": "gprwarn.cli.learn:train",
    "evaluate": "gprwarn.cli.learn:evaluate",
}


class LazyGroup(click.Group):
    """A click group that imports a subcommand's module on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = COMMANDS.get(cmd_name)
        if target is None:
            return None
        module_name, attribute = target.split(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            return None  # announced but not built yet
        return getattr(module, attribute)


@click.group(cls=LazyGroup)
@click.version_option(__version__, prog_name="gprwarn")
def main() -> None:
    """Early warning for tunnels from GPR block surveys."""
