"""The `tenslab` command line: one click group, one module of commands per part of tenslab.

Heavy imports (numpy, the solver, rerun) happen inside the commands, so `tenslab --help`
stays quick.
"""

from __future__ import annotations

import os

import click

from .. import __version__
from ..errors import TenslabError


class TenslabGroup(click.Group):
    """Turns a TenslabError anywhere below into a one-line message and a non-zero exit.

    Set TENSLAB_DEBUG=1 to get the traceback instead.
    """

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


def _register():
    # each module adds its commands to `main`
    from . import calibrate_cmd, hardware_cmd, policy_cmd, relax_cmd, run_cmd, search_cmd, sim_cmd, sweep_cmd  # noqa: F401


_register()
