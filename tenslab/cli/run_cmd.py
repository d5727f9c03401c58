"""`tenslab run`, `tenslab runs`, `tenslab report`: replay experiments on the robot; their run folders."""

from __future__ import annotations

import click

from . import common

DEFAULT_EXPERIMENT = "table3"
RUNS_DIR_HELP = "Folder of run folders (default: ./runs, or $TENSLAB_RUNS)."


def _runs_dir(value):
    from ..runner.store import default_runs_dir
    return default_runs_dir() if value is None else value


runs_dir_option = click.option("--runs-dir", type=click.Path(file_okay=False), default=None, help=RUNS_DIR_HELP)


@click.command("run")
@click.argument("experiment", required=False, metavar="[EXPERIMENT]")
@click.option("--resume", "resume_spec", metavar="RUN",
              help="Finish an interrupted or failed run (a run folder or its id); with --port, on the robot's new "
                   "port (it must be the same robot: firmware serial and robot type are checked).")
@click.option("--name", "run_name", metavar="NAME",
              help="Name of the run (its folder is runs/<time>-NAME; default: the experiment's name). Letters, "
                   "digits, '-', '_' and '.' (not first), at most 100 characters.")
@click.option("--dry-run", is_flag=True,
              help="Plan against the solver alone: predictions (and file measurements); no robot, no run folder.")
@click.option("--port", metavar="URL", help="Robot port, overriding the experiment's (e.g. sim://six-rod?seed=2, "
                                            "socket://127.0.0.1:7777, /dev/ttyACM0, none).")
@click.option("--spawn", is_flag=True, help="Also open a rerun viewer on the live recording.")
@click.option("--quiet", "-q", is_flag=True, help="No progress display (stderr).")
@click.option("--list", "list_only", is_flag=True, help="List the shipped experiments and exit.")
@runs_dir_option
@common.accuracy_options
def run(experiment, resume_spec, run_name, dry_run, port, spawn, quiet, list_only, runs_dir, options):
    """Run an experiment step by step and print the Table-3 style comparison.

    \b
    Examples:
      tenslab run                       # the paper's Table 3 on the simulated six-rod
      tenslab run forward-roll --spawn  # chained COC steps, watched live in rerun
      tenslab run table3 --dry-run      # what would happen: predictions only
      tenslab run --resume runs/20250101-120000-table3
      tenslab run --resume 20250101-120000-table3 --port /dev/ttyACM1   # replugged

    EXPERIMENT is a shipped experiment (see --list) or an experiment .toml file
    (docs/experiment-format.md); without one, the shipped "table3" runs. Each run writes a
    folder runs/<time>-<name>/ (manifest.json, journal.jsonl, samples.parquet, report.md,
    recording.rrd). Ctrl-C puts the robot in its safe state; the run can be resumed.
    """
    import sys
    if not (quiet or list_only) and sys.stderr.isatty():  # at once: the imports and the solver take seconds
        what = f"resuming {resume_spec}" if resume_spec else f"loading experiment {experiment or DEFAULT_EXPERIMENT}"
        click.echo(f"tenslab run: {what} (robot, policies, solver) ...", err=True)
    from ..experiments.loader import load_experiment, shipped_experiments
    from ..runner import session
    from ..runner.progress import Progress
    if list_only:
        for name in shipped_experiments():
            click.echo(name)
        return
    if resume_spec:
        if experiment or dry_run or run_name:
            raise click.UsageError("--resume takes no EXPERIMENT, --dry-run or --name: it reruns what the run ran")
        from ..runner.store import RunFolder
        folder = RunFolder.open(resume_spec, _runs_dir(runs_dir))
        folder.need("units_total")
        outcome = session.resume(resume_spec, runs_dir=_runs_dir(runs_dir), port=port, spawn=spawn,
                                 progress=None if quiet else Progress(folder.manifest["units_total"]))
        return _conclude(outcome)
    exp = load_experiment(experiment or DEFAULT_EXPERIMENT, port=port, name=run_name, options=options)
    progress = None if quiet else Progress(len(exp.units))
    if dry_run:
        outcome = session.dry_run(exp, options=options, sinks=[progress] if progress else [])
        click.echo(outcome.report, nl=False)
        return
    outcome = session.start(exp, runs_dir=_runs_dir(runs_dir), options=options, spawn=spawn,
                            progress=progress)
    _conclude(outcome)


def _conclude(outcome):
    from ..runner.store import COMPLETED, INTERRUPTED
    click.echo(outcome.report, nl=False)
    click.echo(f"\nrun folder: {outcome.run.path}")
    if outcome.status == COMPLETED:
        if outcome.reason:  # every step done, but a finishing write was not (said above): not a success
            click.echo(f"run completed, but its folder is unfinished: {outcome.reason}", err=True)
            raise SystemExit(1)
        return
    click.echo(f"run {outcome.status}: {outcome.reason}", err=True)
    elsewhere = outcome.reason and outcome.reason.startswith(("cannot reach the robot", "cannot open"))
    click.echo(f"resume it with: tenslab run --resume {outcome.run.path}"
               + (" --port URL  (the robot's port now)" if elsewhere else ""), err=True)
    raise SystemExit(130 if outcome.status == INTERRUPTED else 1)


@click.command("runs")
@runs_dir_option
@common.json_option
def runs(runs_dir, as_json):
    """List the run folders: status, experiment, steps done, where an unfinished run stopped.

    Listing repairs what it opens (its only writes): a run left "running" by a process that is
    gone is marked interrupted, and a finished run's missing samples.parquet, report.md or
    recording.rrd is rebuilt from its journal (docs/run-folder.md). Folders a live run holds
    are only read.
    """
    from ..runner.session import write_missing
    from ..runner.store import DAMAGED, DamagedRun, RunFolderError, list_runs
    folders = list_runs(_runs_dir(runs_dir))
    for n, r in enumerate(folders):
        try:
            if r.status != DAMAGED:
                write_missing(r)
        except RunFolderError as exc:
            folders[n] = DamagedRun(r.path, str(exc))
    if as_json:
        common.emit_json([{"id": r.path.name, "path": str(r.path), "status": r.status,
                           "experiment": (r.manifest.get("experiment") or {}).get("name"),
                           "units_done": r.manifest.get("units_done"),
                           "units_total": r.manifest.get("units_total"), "started": r.manifest.get("started"),
                           "stopped": r.manifest.get("stopped"), "position": r.manifest.get("position"),
                           "reason": r.reason if r.status == DAMAGED else r.manifest.get("reason")} for r in folders])
        return
    if not folders:
        click.echo(f"no runs in {_runs_dir(runs_dir)}")
        return
    click.echo(f"{'run':40} {'status':12} {'steps':>7}  where / why")
    for r in folders:
        m = r.manifest
        steps = f"{m.get('units_done') or 0}/{m.get('units_total', '?')}" if m else "-"
        note = ""
        if r.status == DAMAGED:
            note = r.reason
        elif r.status != "completed":
            p = m.get("position") or {}
            note = f"step {p.get('unit', '-')} {p.get('stage') or ''}".strip()
            if m.get("reason"):
                note += f": {m['reason']}"
        click.echo(f"{r.path.name:40} {r.status:12} {steps:>7}  {note}")


@click.command("report")
@click.argument("run_spec", metavar="RUN")
@click.option("--recording", is_flag=True, help="Also rebuild recording.rrd from the journal.")
@runs_dir_option
def report(run_spec, recording, runs_dir):
    """Print a run's report (rebuilt from its journal if the run did not finish)."""
    from ..runner.report import build_report
    from ..runner.session import write_derived, write_missing
    from ..runner.store import COMPLETED, RECORDING, REPORT, RunFolder, RunFolderError
    run = RunFolder.open(run_spec, _runs_dir(runs_dir))  # a run killed in its finishing writes is finished here
    run.need("experiment", "edges")
    write_missing(run)  # a finished run's samples.parquet, report.md or recording, if one is missing
    path = run.path / REPORT
    if run.status == COMPLETED and path.exists() and not recording:
        click.echo(path.read_text(encoding="utf-8", errors="replace"), nl=False)
        return
    records = run.records()
    text = build_report(run.manifest, records)
    if run.try_acquire():  # only a run no process is writing may be rewritten
        try:
            problems = write_derived(run, records, text, only=(REPORT, RECORDING) if recording else (REPORT,))
        finally:
            run.release()
        if problems:
            raise RunFolderError("; ".join(problems.values()))
    click.echo(text, nl=False)
