"""`tenslab sweep SPEC.toml` and `tenslab sweep report DIR`: design sweeps on Dask."""

from __future__ import annotations

import logging
import os
import shlex
from pathlib import Path

import click

from ..errors import TenslabError
from . import common


class _SweepGroup(click.Group):
    """`tenslab sweep SPEC ...` runs SPEC: a first argument that is not a subcommand means `run`."""

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


@click.group(cls=_SweepGroup)
def sweep():
    """Design sweeps: many robot designs x many searches, run on a Dask cluster.

    \b
    tenslab sweep SPEC.toml [--out DIR] [--workers N | --scheduler tcp://HOST:PORT]
    tenslab sweep report DIR

    SPEC is a sweep file (docs/sweep-format.md) or a shipped example (stiffness). Every
    finished task is written to DIR at once: rerunning the same command resumes.
    """


@sweep.command()
@click.argument("spec", metavar="SPEC")
@click.option("--out", "out", metavar="DIR", help="Results folder (default: sweep-NAME). Rerun with the same DIR to resume.")
@click.option("--workers", type=click.IntRange(min=0), default=None,
              help="Worker processes of a local Dask cluster (default: the cores); 0: every task in this process.")
@click.option("--scheduler", metavar="tcp://HOST:PORT", help="A running Dask scheduler to use instead of a local cluster.")
@click.option("--progress/--no-progress", default=None, help="Progress on stderr redrawn in place (default: on a terminal; "
                                                             "otherwise a line every 5 s).")
@common.json_option
def run(spec, out, workers, scheduler, progress, as_json):
    """Run (or resume) the sweep SPEC: one row per design x task in DIR/results/.

    SPEC: a sweep file (format: docs/sweep-format.md) or a shipped example (stiffness).
    Rerunning the same command skips the tasks done and retries the failed ones; the rows'
    columns are in docs/sweeps.md.

    \b
    Examples:
      tenslab sweep stiffness --out stiffness-sweep          # local cluster, one worker per core
      tenslab sweep my-sweep.toml --workers 0                # no Dask: in this process
      tenslab sweep my-sweep.toml --scheduler tcp://10.0.0.5:8786
    """
    from ..sweeps import load_sweep, run_sweep

    if scheduler and workers is not None:
        raise TenslabError("--scheduler and --workers exclude each other (a running cluster has its own workers)")
    sweep_spec = load_sweep(spec)
    folder = Path(out or f"sweep-{sweep_spec.name}")
    try:
        if workers == 0:
            summary = run_sweep(sweep_spec, folder, None, progress)
        else:
            with _client(scheduler, workers) as client:
                summary = run_sweep(sweep_spec, folder, client, progress)
    except KeyboardInterrupt:
        again = f"tenslab sweep {shlex.quote(str(spec))} --out {shlex.quote(str(folder))}" + (
            f" --scheduler {shlex.quote(scheduler)}" if scheduler else
            f" --workers {workers}" if workers is not None else "")
        click.echo(f"\nsweep {sweep_spec.name} interrupted: every task that finished is kept in {folder}/results/; "
                   f"resume with: {again}", err=True)
        raise SystemExit(130) from None
    if as_json:
        common.emit_json(summary.json(folder))
    else:
        click.echo(f"sweep {sweep_spec.name}: {summary.done} done, {summary.failed} failed, {summary.skipped} done "
                   f"before, of {summary.total} tasks in {summary.seconds:.1f} s on {summary.workers or 1} worker(s) "
                   f"({summary.where}); results in {folder / 'results.parquet'}; `tenslab sweep report {folder}`")


class _client:
    """A Dask client: on a running scheduler, or on a LocalCluster of `workers` processes."""

    def __init__(self, scheduler, workers):
        self.scheduler, self.workers = scheduler, workers
        self.cluster = self.client = None

    def __enter__(self):
        from distributed import Client, LocalCluster
        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout="10s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise TenslabError(f"--scheduler {self.scheduler}: no Dask scheduler answers ({exc})") from None
            return self.client
        n = self.workers or os.cpu_count() or 1
        # One thread per worker process: each task is a whole search, Dask runs one per core.
        self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                    silence_logs=logging.ERROR)  # not Dask's shutdown chatter on stderr
        self.client = Client(self.cluster)
        return self.client

    def __exit__(self, *exc):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


@sweep.command()
@click.argument("folder", metavar="DIR", type=click.Path(file_okay=False, path_type=Path))
@common.json_option
def report(folder, as_json):
    """The best designs per criterion, and DIR/report/PARAM.png: every criterion against each swept parameter.

    Criteria (lower is better): the policy's heuristic (cm in the text and plots, m in JSON),
    its actuation energy (J) and how many edges it moves off the neutral; energy and edges
    rank only policies that step (heuristic <= 0). Several seeds of one search count with
    their best.
    """
    from ..sweeps.report import report_lines, summarize, write_plots

    summary = summarize(folder)
    paths = write_plots(folder, summary)
    if as_json:
        common.emit_json({k: v for k, v in summary.items() if not k.startswith("_")} | {"plots": [str(p) for p in paths]})
    else:
        for line in report_lines(summary, paths):
            click.echo(line)
