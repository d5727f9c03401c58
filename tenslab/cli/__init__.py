"""The `tenslab` command line: one click group, one module of commands per part of tenslab.

The top-level commands are loaded lazily (click's LazyGroup pattern): COMMANDS maps each
name to the "module:attribute" that defines it and to its one-line summary, so `tenslab
--help` lists them without importing a single command module, and `tenslab relax` imports
relax_cmd alone. Heavy imports (numpy, the solver, rerun) happen inside the commands.
"""

from __future__ import annotations

import importlib
import os

import click

from .. import __version__
from ..errors import TenslabError

# name -> ("module:attribute", the first paragraph of the command's docstring). The summary
# is what `--help` shortens, as click does with a loaded command's help
# (tests/test_cli_lazy.py checks it against each docstring and that no command is missing).
COMMANDS = {
    "calibrate": ("calibrate_cmd:calibrate", "Calibrate springs and actuators (docs/calibration.md)."),
    "estop": ("hardware_cmd:estop", "Emergency stop: every actuator stops and motion is refused until cleared."),
    "firmware": ("firmware_cmd:firmware",
                 "The reference firmware: serve it on the simulated robot, check any firmware's conformance."),
    "move": ("hardware_cmd:move",
             "Move edges to lengths in cm (the others stay), e.g. tenslab move --port URL 1-5=25 2-7=22."),
    "policy": ("policy_cmd:policy", "Show, check, predict, map by symmetry and chain policy files."),
    "ports": ("hardware_cmd:ports", "List this machine's serial ports."),
    "probe": ("hardware_cmd:probe", "Handshake with the firmware and show its channels and status (changes nothing)."),
    "relax": ("relax_cmd:relax", "Relax the robot for an actuation and print each edge's predicted length."),
    "report": ("run_cmd:report", "Print a run's report (rebuilt from its journal if the run did not finish)."),
    "run": ("run_cmd:run", "Run an experiment step by step and print the Table-3 style comparison."),
    "runs": ("run_cmd:runs", "List the run folders: status, experiment, steps done, where an unfinished run stopped."),
    "search": ("search_cmd:search", "Search a policy for a step: greedy (binary actuation) or MGMC (Monte Carlo)."),
    "sim": ("sim_cmd:sim", "The simulated robot (the same firmware protocol as a real one)."),
    "sweep": ("sweep_cmd:sweep", "Design sweeps: many robot designs x many searches, run on a Dask cluster."),
}


class TenslabGroup(click.Group):
    """Loads its commands from COMMANDS on first use, and turns a TenslabError anywhere below
    into a one-line message and a non-zero exit.

    Set TENSLAB_DEBUG=1 to get the traceback instead.
    """

    def list_commands(self, ctx):
        return sorted(COMMANDS)

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        module, _, attribute = COMMANDS[name][0].partition(":")
        return getattr(importlib.import_module(f".{module}", __name__), attribute)

    def format_commands(self, ctx, formatter):
        # click.Group.format_commands with the summaries of COMMANDS in place of the loaded
        # commands: the same rows, shortened to the same width, and no command module imported
        summaries = {name: click.Command(name, help=summary) for name, (_, summary) in COMMANDS.items()}
        limit = formatter.width - 6 - max(map(len, summaries))
        with formatter.section("Commands"):
            formatter.write_dl([(name, summaries[name].get_short_help_str(limit)) for name in self.list_commands(ctx)])

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except TenslabError as exc:
            if os.environ.get("TENSLAB_DEBUG"):
                raise
            raise click.ClickException(str(exc)) from None


@click.group(cls=TenslabGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="tenslab")
def main():
    """tenslab: predict, search, drive and calibrate spherical tensegrity robots.

    Lengths on the command line are in cm (as the paper prints them); files and --json
    output are in SI units (m, N, J, s).
    """
