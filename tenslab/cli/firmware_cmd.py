"""`tenslab firmware serve` (the reference firmware behind a pty, on tenslab's plant) and
`tenslab firmware check` (the conformance suite, against any firmware on any port)."""

from __future__ import annotations

import time

import click

from . import common


@click.group()
def firmware():
    """The reference firmware: serve it on the simulated robot, check any firmware's conformance."""


@firmware.command()
@click.option("--port", "url", required=True, metavar="URL",
              help="The firmware's port: a device (/dev/ttyACM0), /dev/pts/N, socket://127.0.0.1:7777 or sim://six-rod.")
@common.json_option
def check(url, as_json):
    """Run the conformance suite (each clause of docs/protocol.md) against a firmware; exit 1 on any failure.

    It makes only small moves within range, holds at the end, and clears only the latches it
    raised itself. Progress on stderr.

    \b
    Example:
      tenslab firmware check --port /dev/ttyACM0
    """
    import dataclasses

    from ..firmware.check import check_port, print_progress, summary

    start = time.monotonic()
    results = check_port(url, progress=print_progress)
    seconds = time.monotonic() - start
    click.echo(summary(results, seconds), err=True)
    if as_json:
        common.emit_json([{k: v for k, v in dataclasses.asdict(r).items() if k != "seconds"} for r in results])
    failed = any(r.ok is False for r in results)
    not_run = any(r.ok is None for r in results)
    raise SystemExit(1 if failed else 2 if not_run else 0)
