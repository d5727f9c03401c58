"""Running an experiment end to end: a run folder, the robot, the sinks, and how the run ends.

    >>> outcome = start(load_experiment("table3"), runs_dir="runs")   # a new run folder
    >>> outcome = resume("runs/20250101-120000-table3")               # finish an interrupted one
    >>> records = dry_run(load_experiment("table3"))                  # the solver alone, no robot

Whatever happens, the run folder is left readable and says how the run ended: the journal
holds every record, the manifest the status and where it stopped, the report and the
recording what was done so far. The finishing writes go in one order (docs/run-folder.md,
"How a run ends"): the journal's `run_end`, then samples.parquet, report.md and the
recording, and the manifest's final status last; Ctrl-C and SIGTERM wait for them. A
process killed among them leaves a journal ending in `run_end`, from which the next open
finishes them (finish_from_journal).
"""

from __future__ import annotations

import dataclasses
import platform
import sys
from pathlib import Path

from .. import __version__
from ..errors import TenslabError
from ..experiments.loader import Experiment, experiment_from_text
from ..fileio import read_text, write_atomic
from ..relax.options import SolverOptions
from .executor import Executor, MemoryJournal
from .lifecycle import Lifecycle, on_stop_signals  # noqa: F401 (on_stop_signals: re-exported)
from .plan import plan
from .predict import Predictor
from .records import Kind
from .robot import sim_start_url
from .stops import RunStopped
from .store import (
    COMPLETED,
    DERIVED,
    EXPERIMENT,
    FAILED,
    RECORDING,
    REPORT,
    RUNNING,
    SAMPLES,
    RunFolder,
    RunFolderError,
    RunWriteError,
    disk_message,
    trace,
)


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
    if experiment.port is not None:
        check_port(experiment.port)
    run = RunFolder.create(Path(runs_dir), experiment.name, _manifest(experiment, options) | {
        "status": RUNNING, "started": None, "units_done": 0}, experiment.text)
    return _execute(run, experiment, frozenset(), options, spawn, progress, robot_factory)


def check_port(url: str) -> None:
    """What a port refuses before it is opened (a typo'd scheme, a sim:// option out of range,
    another process holding it), said in one line before a run folder is made: a start refused
    there leaves no failed run to resume. Taking and giving back the port's owner lock is the
    connect's own test."""
    from .. import portowner
    from ..drivers.ports import check_url
    check_url(url)
    if url.lower().startswith("sim://"):
        from ..robots import load_robot
        from ..sim.config import parse_url
        load_robot(parse_url(url)[0])

    def nothing():
        return {}
    portowner.release(portowner.claim(url, nothing), nothing)


def resume(spec, *, runs_dir=None, port: str | None = None, spawn: bool = False, progress=None,
           robot_factory=None) -> Outcome:
    """Finish an interrupted or failed run: the steps its journal does not mark done, same settings.

    `port` (e.g. the robot's new device name after replugging) replaces the port of the last
    attempt; the robot found there must be the one the run started on (firmware serial, robot).
    """
    run = RunFolder.open(spec, runs_dir)
    if run.status == COMPLETED:
        rebuilt = write_missing(run)
        raise RunFolderError(f"run {run.path.name} is already completed; nothing to resume"
                             + (f" (rebuilt {', '.join(rebuilt)} from its journal)" if rebuilt else ""))
    run.acquire()
    try:
        experiment = run_experiment(run, port)
        done = frozenset(r["unit"] for r in run.records() if r["kind"] == Kind.UNIT_DONE)
    except BaseException:
        run.release()
        raise
    options = SolverOptions.from_manifest(run.manifest["solver"])
    return _execute(run, experiment, done, options, spawn, progress, robot_factory, resumed=True)


def run_experiment(run: RunFolder, port: str | None = None) -> Experiment:
    """The experiment a run ran, from the run's own copy, on `port` (default: its last attempt's)."""
    run.need("experiment", "edges", "solver")
    m = run.manifest
    try:
        exp = m["experiment"]
        options = SolverOptions.from_manifest(m["solver"])
        source, base_dir = exp["file"], Path(exp["base_dir"])
        attempts = [a for a in m.get("attempts") or [] if "port" in a]
        port = port or (attempts[-1]["port"] if attempts else exp["port"]) or "none"
    except (KeyError, TypeError) as exc:
        raise RunFolderError(f"{run.path / 'manifest.json'}: key {exc} is missing: damaged run folder") from None
    path = run.path / EXPERIMENT
    if not path.exists():
        raise RunFolderError(f"{path}: missing (the run's copy of its experiment): damaged run folder")
    experiment = experiment_from_text(read_text(path, RunFolderError), source, base_dir, port=port,
                                      options=options)
    if experiment.robot.edge_names(experiment.numbering) != m["edges"]:
        raise RunFolderError(f"run {run.path.name}: the robot's edges changed since the run started")
    return experiment


def _manifest(experiment: Experiment, options: SolverOptions) -> dict:
    return {"experiment": experiment.summary() | {"base_dir": str(experiment.base_dir.resolve())},
            "robot": {"name": experiment.robot.name, "source": experiment.robot.source,
                      "numbering": experiment.numbering or experiment.robot.numbering},
            "edges": experiment.robot.edge_names(experiment.numbering), "units_total": len(experiment.units),
            "solver": options.manifest(), "tenslab_version": __version__, "notes": list(experiment.notes),
            "host": platform.node(), "python": platform.python_version()}


def _predictor(experiment: Experiment, options: SolverOptions) -> Predictor:
    return experiment.model.replace(options=options).predictor


def _execute(run: RunFolder, experiment, done, options, spawn, progress, robot_factory, resumed=False) -> Outcome:
    """One attempt of the run on the session engine (lifecycle.py): the recording, the robot, the plan."""
    from .dashboard import Dashboard
    from .robot import DriverRobot
    previous = run.records()
    parts = {"board": None, "report": ""}
    life = Lifecycle(run, Kind.RUN_END, port=experiment.port, resumed=resumed, done=sorted(done), what="run")

    note = getattr(progress, "note", None) or (lambda text: None)  # what it is doing, said at once

    def body(life):
        note(f"run folder {run.path}; opening the recording")
        board = parts["board"] = Dashboard(run.path / "recording.rrd", experiment.robot, experiment.numbering,
                                           experiment.scene, recording_id=run.path.name, spawn=spawn)
        for r in previous:  # a resumed run's recording starts with everything the journal already holds
            board.handle(r)
        sinks = [s for s in (progress, board) if s is not None]
        executor = Executor(experiment, _predictor(experiment, options), run, sinks=sinks, attempt=life.attempt,
                            stop=life.stop)
        if experiment.port is not None and len(done) < len(experiment.units):  # else: nothing to move
            note(f"connecting to the robot on {experiment.port}")
            _connect(experiment, robot_factory or DriverRobot.open, executor, run, resumed, life)
            _preflight(experiment, life.robot, done)
        executor.record(Kind.RUN_START, attempt=life.attempt, resumed=resumed, done=sorted(done),
                        port=experiment.port, firmware=life.robot.info if life.robot else None)
        note("predicting the first step (the solver's compiled kernel loads on first use)")
        executor.run(plan(experiment, done))

    def finish(life, status, reason):
        parts["report"], status, reason = _finish(run, status, reason, life.robot, parts["board"])
        return status, reason

    status, reason = life.live(body, finish)
    return Outcome(run, status, reason, parts["report"])


def _connect(experiment, factory, executor, run, resumed, life):
    """Open the robot's port and arm it in the session engine; a failure stops the run before
    anything is commanded (a robot refused is closed and left as it is)."""
    try:
        robot = factory(sim_start_url(experiment), experiment.robot)
    except TenslabError as exc:
        raise RunStopped(FAILED, f"cannot reach the robot on {experiment.port}: {exc}") from exc
    except OSError as exc:
        raise RunStopped(FAILED, f"cannot open {experiment.port}: {exc}") from exc
    if resumed:
        _same_robot(run, robot, experiment.port)
    _calibrated_robot(experiment, robot)
    executor.attach(robot)
    life.arm(robot)
    run.write_manifest(firmware=robot.info, notes=_notes(run, _ramp_note(experiment, robot)))
    try:
        robot.prepare(resumed, run.records(), executor.record)  # never clears a person's emergency stop
    except BaseException:
        life.disarm()
        robot.close()  # refused: let go of the port at once (nothing was commanded)
        raise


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


def _same_robot(run: RunFolder, robot, port) -> None:
    """A resumed run goes on only on the robot it started on (a replugged robot may change port)."""
    before = run.manifest.get("firmware") or {}
    now = robot.info
    for key in ("robot", "serial"):
        if before.get(key) is not None and now.get(key) != before.get(key):
            robot.close()
            raise RunStopped(FAILED, f"the robot on {port} has firmware {key} {now.get(key)!r}, the run started on "
                                     f"{before.get(key)!r}: not the same robot; nothing was commanded")


def _calibrated_robot(experiment, robot) -> None:
    """A calibration is applied only on the robot it was made on (or on purpose: experiment.calibration_serial)."""
    from ..calibration.files import CalibrationFileError, check_serial
    if experiment.model.calibration is None:
        return
    try:
        check_serial(experiment.model.calibration, robot.info.get("serial", ""), experiment.calibration_serial,
                     'set experiment.calibration_serial = "{serial}"')
    except CalibrationFileError as exc:
        robot.close()
        raise RunStopped(FAILED, f"{exc}; nothing was commanded") from None


def _ramp_note(experiment, robot) -> str | None:
    """The dynamic scene simulates each landing with the actuation ramped over roll.ramp_s; a
    robot whose actuators take much longer or shorter lands otherwise: the report says so."""
    import numpy as np
    speed = getattr(robot, "actuator_speed_m_s", None)
    roll = experiment.model.roll
    if roll is None or not speed:
        return None
    takes = max(float(np.max(np.abs(p.d - p.neutral_d))) / min(u.ramp_speed, speed)
                for u in experiment.units for p in u.parts)
    if roll.ramp_s / 1.5 <= takes <= roll.ramp_s * 1.5:
        return None
    return (f"the dynamic scene's landings are simulated with a {roll.ramp_s:g} s ramp; this robot's actuators "
            f"({speed:g} m/s, ramp {min(u.ramp_speed for u in experiment.units):g} m/s) take up to {takes:.1f} s "
            f"(scene.ramp_s = {takes:.1f} would match)")


def _notes(run: RunFolder, note: str | None) -> list[str]:
    notes = list(run.manifest.get("notes") or [])
    return notes + [note] if note and note not in notes else notes


def _finish(run: RunFolder, status, reason, robot, board=None) -> tuple[str, str, str | None]:
    """Close the robot, then the derived files, and the manifest's final status last, whatever happened.

    A derived file that cannot be written (disk full) leaves the manifest as it was: the next
    open finishes the writes from the journal. Returns (report, status, reason)."""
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
    run.conclude(status, reason, link=link)
    records = _readable(run)
    report = build_report(run.manifest, records)
    problems = write_derived(run, records, report, only=DERIVED if board is not None else (SAMPLES, REPORT),
                             board=board)
    if problems:
        first = next(iter(problems.values()))
        _warn(f"{', '.join(problems)} not written ({first}); `tenslab report {run.path}` writes "
              f"{'them' if len(problems) > 1 else 'it'} from the journal once it can")
        return report, status, reason or first
    try:
        run.write_manifest()
        trace(f"wrote manifest.json status={status}")
    except RunWriteError as exc:
        _warn(f"{exc}; the run folder says \"running\" until it is opened again (`tenslab runs`)")
        reason = f"{reason}; {exc}" if reason else str(exc)
    return report, status, reason


def _readable(run: RunFolder) -> list[dict]:
    try:
        return run.records()
    except RunFolderError as exc:
        _warn(str(exc))
        return []


def write_derived(run: RunFolder, records: list[dict], report: str, only=DERIVED, board=None) -> dict:
    """samples.parquet, report.md and the recording, from the journal, each atomic; in that order.

    `board`: the live recording (closed with the report) instead of one rebuilt from the journal.
    Returns {file: why} of those that could not be written."""
    problems = {}
    writers = {SAMPLES: lambda: run.compact(records), REPORT: lambda: write_atomic(run.path / REPORT, report),
               RECORDING: (lambda: board.close(report)) if board is not None else lambda: _rebuild_recording(run, report)}
    for name in (n for n in DERIVED if n in only):
        try:
            writers[name]()
            trace(f"wrote {name}")
        except OSError as exc:
            problems[name] = disk_message(run.path / name, exc)
    return problems


def _rebuild_recording(run: RunFolder, report: str) -> None:
    from .dashboard import rebuild
    exp = run_experiment(run, "none" if run.manifest["experiment"].get("port") is None else None)
    rebuild(run, exp.robot, exp.numbering, exp.scene, report)


def finish_from_journal(run: RunFolder, run_end: dict) -> None:
    """A run whose process died during the finishing writes (the journal ends with `run_end`,
    the manifest still says running): write them now, the manifest last. Needs the lock."""
    from .report import build_report
    run.conclude(run_end["status"], run_end.get("reason"), stopped=run_end.get("time"), last_seq=run_end["seq"])
    records = run.records()
    report = build_report(run.manifest, records)
    problems = write_derived(run, records, report)
    if problems:
        raise RunFolderError(f"{run.path}: its finishing writes cannot be done: {'; '.join(problems.values())}")
    run.write_manifest()


def write_missing(run: RunFolder) -> list[str]:
    """Rebuild whichever derived file of a finished run is missing (deleted, or never written)."""
    from .report import build_report
    missing = [name for name in DERIVED if not (run.path / name).exists()]
    if not missing or run.status == RUNNING or not run.try_acquire():
        return []
    try:
        records = run.records()
        problems = write_derived(run, records, build_report(run.manifest, records), only=missing)
    finally:
        run.release()
    if problems:
        raise RunFolderError(f"{run.path}: cannot rebuild {', '.join(problems)}: {'; '.join(problems.values())}")
    return missing


def _warn(text: str) -> None:
    print(f"tenslab: {text}", file=sys.stderr, flush=True)
