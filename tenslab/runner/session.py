"""Running an experiment end to end: a run folder, the robot, the sinks, and how the run ends.

    >>> outcome = start(load_experiment("table3"), runs_dir="runs")   # a new run folder
    >>> outcome = resume("runs/20250101-120000-table3")               # finish an interrupted one
    >>> records = dry_run(load_experiment("table3"))                  # the solver alone, no robot

Whatever happens, the run folder is left readable and says how the run ended: the journal
holds every record, the manifest the status and where it stopped, the report and the
recording what was done so far.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import signal
from pathlib import Path

from .. import __version__
from ..errors import TenslabError
from ..experiments.loader import Experiment, experiment_from_text
from .executor import Executor, MemoryJournal, RunStopped, Terminated
from .plan import plan
from .predict import Predictor
from ..fileio import write_atomic
from ..relax.options import SolverOptions
from .store import COMPLETED, EXPERIMENT, FAILED, INTERRUPTED, REPORT, RUNNING, RunFolder, RunFolderError


@dataclasses.dataclass
class Outcome:
    run: RunFolder | None
    status: str
    reason: str | None
    report: str


def dry_run(experiment: Experiment, *, options: SolverOptions | None = None, sinks=()) -> Outcome:
    """The plan against the solver alone: predictions (and file measurements), no robot, no folder.

    options: the relaxations' SolverOptions (default the experiment model's), recorded in the report."""
    from .report import build_report
    options = options or experiment.model.options
    journal = MemoryJournal()
    Executor(experiment, _predictor(experiment, options), journal, sinks=sinks).run(plan(experiment))
    manifest = _manifest(experiment, options) | {"status": "dry run", "id": "(dry run)"}
    return Outcome(None, "dry run", None, build_report(manifest, journal.records()))


def start(experiment: Experiment, *, runs_dir, options: SolverOptions | None = None,
          spawn: bool = False, progress=None, robot_factory=None) -> Outcome:
    """A new run of `experiment` in a new folder of `runs_dir`; options: as for dry_run."""
    options = options or experiment.model.options
    run = RunFolder.create(Path(runs_dir), experiment.name, _manifest(experiment, options) | {
        "status": RUNNING, "started": None, "units_done": 0}, experiment.text)
    return _execute(run, experiment, frozenset(), options, spawn, progress, robot_factory)


def resume(spec, *, runs_dir=None, spawn: bool = False, progress=None, robot_factory=None) -> Outcome:
    """Finish an interrupted or failed run: the steps its journal does not mark done, same settings."""
    run = RunFolder.open(spec, runs_dir)
    if run.status == COMPLETED:
        raise RunFolderError(f"run {run.path.name} is already completed; nothing to resume")
    run.acquire()
    try:
        m = run.manifest
        options = SolverOptions.from_manifest(m["solver"])
        experiment = experiment_from_text((run.path / EXPERIMENT).read_text(), m["experiment"]["file"],
                                          Path(m["experiment"]["base_dir"]), port=m["experiment"]["port"] or "none",
                                          options=options)
        if experiment.robot.edge_names(experiment.numbering) != m["edges"]:
            raise RunFolderError(f"run {run.path.name}: the robot's edges changed since the run started")
        done = frozenset(r["unit"] for r in run.records() if r["kind"] == "unit_done")
    except BaseException:
        run.release()
        raise
    return _execute(run, experiment, done, options, spawn, progress, robot_factory, resumed=True)


def _manifest(experiment: Experiment, options: SolverOptions) -> dict:
    return {"experiment": experiment.summary() | {"base_dir": str(experiment.base_dir.resolve())},
            "robot": {"name": experiment.robot.name, "source": experiment.robot.source,
                      "numbering": experiment.numbering or experiment.robot.numbering},
            "edges": experiment.robot.edge_names(experiment.numbering), "units_total": len(experiment.units),
            "solver": options.manifest(), "tenslab_version": __version__,
            "host": platform.node(), "python": platform.python_version()}


def _predictor(experiment: Experiment, options: SolverOptions) -> Predictor:
    return experiment.model.replace(options=options).predictor


def _execute(run: RunFolder, experiment, done, options, spawn, progress, robot_factory, resumed=False) -> Outcome:
    from .dashboard import Dashboard
    from .robot import DriverRobot
    previous = run.records()
    board = None
    robot = None
    status, reason = FAILED, "the run did not start"
    restore = _on_sigterm()
    try:
        run.open_journal()
        board = Dashboard(run.path / "recording.rrd", experiment.robot, experiment.numbering, experiment.scene,
                          recording_id=run.path.name, spawn=spawn)
        for r in previous:  # a resumed run's recording starts with everything the journal already holds
            board.handle(r)
        attempt = run.start_attempt(port=experiment.port, resumed=resumed, done=sorted(done))
        if run.manifest.get("started") is None:
            run.write_manifest(started=run.manifest["attempts"][0]["started"])
        sinks = [s for s in (progress, board) if s is not None]
        executor = Executor(experiment, _predictor(experiment, options), run, sinks=sinks, attempt=attempt)
        try:
            if experiment.port is not None:
                robot = _connect(experiment, robot_factory or DriverRobot.open, executor, run, resumed)
                _preflight(experiment, robot, done)
            executor.record("run_start", attempt=attempt, resumed=resumed, done=sorted(done),
                            port=experiment.port, firmware=robot.info if robot else None)
            executor.run(plan(experiment, done))
            status, reason = COMPLETED, None
        except KeyboardInterrupt as exc:
            status = INTERRUPTED
            reason = _last_stop(run) or ("SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C")
        except RunStopped as exc:
            status, reason = exc.status, exc.reason
        except TenslabError as exc:
            status, reason = FAILED, str(exc)
        except Exception as exc:
            status, reason = FAILED, f"internal error: {type(exc).__name__}: {exc}"
            raise
        finally:
            executor.record("run_end", status=status, reason=reason)
    finally:
        report = _finish(run, status, reason, robot)
        if board is not None:
            board.close(report)
        run.release()
        restore()
    return Outcome(run, status, reason, report)


def _connect(experiment, factory, executor, run, resumed):
    """Open the robot's port; a failure stops the run before anything is commanded."""
    try:
        robot = factory(experiment.port, experiment.robot)
    except TenslabError as exc:
        raise RunStopped(FAILED, f"cannot reach the robot on {experiment.port}: {exc}") from exc
    except OSError as exc:
        raise RunStopped(FAILED, f"cannot open {experiment.port}: {exc}") from exc
    executor.attach(robot)
    run.write_manifest(firmware=robot.info)
    robot.prepare(resumed)  # an interrupted attempt left its emergency stop latched
    return robot


def _preflight(experiment, robot, done) -> None:
    """Every actuation of the plan within the driver's calibrated ranges, before anything moves."""
    for unit in experiment.units:
        if unit.key in done:
            continue
        for policy in unit.parts:
            for what, d in (("actuation", policy.d), ("neutral", policy.neutral_d)):
                try:
                    robot.check(d)
                except TenslabError as exc:
                    raise RunStopped(FAILED, f"preflight, step {unit.key} ({unit.name}), policy {policy.name} "
                                             f"{what}: {exc}; nothing was commanded") from exc


def _finish(run: RunFolder, status, reason, robot) -> str:
    """Close the robot, then write the manifest, samples.parquet and report.md, whatever happened."""
    from .report import build_report
    link = None
    if robot is not None:
        try:
            link = robot.stats()
        finally:
            try:
                robot.close()
            except Exception:  # noqa: BLE001 (a dead link may not close cleanly; the run is over anyway)
                pass
    run.finish(status, reason, link=link)
    run.compact()
    report = build_report(run.manifest, run.records())
    write_atomic(run.path / REPORT, report)
    return report


def _last_stop(run: RunFolder) -> str | None:
    stops = [r for r in run.records() if r["kind"] == "stopped"]
    return stops[-1]["reason"] if stops else None


def _on_sigterm():
    """SIGTERM raises Terminated (a KeyboardInterrupt) in the main thread; returns the undo."""
    if os.name != "posix":
        return lambda: None
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread
        return lambda: None
    return lambda: signal.signal(signal.SIGTERM, previous)


def _raise_terminated(signum, frame):
    raise Terminated()
