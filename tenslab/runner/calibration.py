"""Calibrating on the robot as a session folder, journaled like a run (docs/calibration.md).

    calibrations/<YYYYmmdd-HHMMSS>-<robot>/
      manifest.json    what is calibrated and how (robot, port, schedule, repeats, speeds, --out),
                       the firmware's handshake, status, attempts; rewritten atomically
      journal.jsonl    one `pose` record per pose as soon as it is read (flushed and fsync'd):
                       Ctrl-C, SIGTERM or SIGKILL keep every pose read before them
      schedule.csv     the poses in order (what `tenslab calibrate --resume` reads the rest of)
      recording.csv    every pose's readings (the recording format), once all are read

The folder is a `store.RunFolder` of its own format: the same lock (a dead process is told from
a live one), atomic manifest, durable journal and torn-line repair as a run folder.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from ..errors import TenslabError
from .records import Kind
from .store import COMPLETED, FAILED, INTERRUPTED, MANIFEST, RUNNING, RunFolder, RunFolderError, per_edge  # noqa: F401 (COMPLETED, FAILED, INTERRUPTED: cli/calibrate_cmd.py reads them as session.*)

FORMAT = "tenslab-calibration-session"
SCHEDULE, RECORDING = "schedule.csv", "recording.csv"
# latches a resume may clear: the watchdog trips by itself when the interrupted attempt's process
# died. Every other latch (ESTOP above all) was set by a person or a fault: a person clears it.
CLEARABLE = ("WDOG",)


class CalibrationFolder(RunFolder):
    FORMAT, DEFINITION = FORMAT, SCHEDULE


def default_dir() -> Path:
    return Path(os.environ.get("TENSLAB_CALIBRATIONS", "calibrations"))


def create(robot, schedule, settings: dict, directory) -> CalibrationFolder:
    """A new session folder for `schedule` on `robot`; `settings` go to the manifest as given."""
    manifest = {"kind": "calibration", "status": RUNNING, "started": None,
                "robot": {"name": robot.name, "source": robot.source, "numbering": robot.numbering},
                "edges": robot.edge_names(), "poses_total": len(schedule), "poses_done": 0,
                "schedule": {"seed": schedule.seed, "margin_m": schedule.margin,
                             "fit": schedule.sets.count("fit"), "holdout": schedule.sets.count("holdout")},
                **settings}
    return CalibrationFolder.create(Path(directory), robot.name, manifest, schedule.to_csv_text(robot))


def open_folder(spec, directory=None) -> CalibrationFolder:
    """A session folder by path or by id in `directory`; a dead "running" one becomes "interrupted"."""
    path = Path(spec)
    if not (path / MANIFEST).exists() and directory is not None:
        path = Path(directory) / str(spec)
    if not (path / MANIFEST).exists():
        raise RunFolderError(f"{spec}: not a calibration session (no {MANIFEST}"
                             + (f"; sessions are in {directory}" if directory is not None else "") + ")")
    return CalibrationFolder.open(path)


def load_schedule(folder: CalibrationFolder, robot):
    from ..calibration.schedule import load_schedule as load
    head = folder.manifest["schedule"]
    return load(folder.path / SCHEDULE, robot, margin=head["margin_m"], seed=head["seed"])


def poses_done(folder: CalibrationFolder) -> dict[int, dict]:
    """pose index -> its journal record (the first, should a pose ever be read twice)."""
    done = {}
    for r in folder.records():
        if r["kind"] == Kind.POSE:
            done.setdefault(r["pose"], r)
    return done


def check_robot(folder: CalibrationFolder, robot, handshake: dict) -> None:
    """A resumed session goes on with the robot it started on (its serial), whatever the port."""
    first = folder.manifest.get("firmware") or {}
    if first.get("serial") and handshake.get("serial") != first["serial"]:
        raise TenslabError(f"calibration {folder.path.name} was started on robot {first['serial']}, the port "
                           f"reaches {handshake.get('serial')}: a session's readings must come from one robot")
    if folder.manifest["edges"] != robot.edge_names():
        raise TenslabError(f"calibration {folder.path.name}: the robot's edges changed since the session started")


def prepare(folder: CalibrationFolder, driver, port: str) -> None:
    """Before anything moves: a latch the watchdog set (a killed attempt) is cleared and journaled;
    any other (an emergency stop a person pressed, a fault) refuses, saying how to clear it. The
    clear is conditional on the ESTOP count read here: a stop arriving in between stays latched."""
    from ..drivers.errors import NoConditionalClear, StaleClear
    status = driver.status()
    latches = tuple(status.latches)
    if not latches:
        return
    others = [latch for latch in latches if latch not in CLEARABLE]
    if others:
        folder.append(Kind.LATCH, latches=list(latches), action="refused: left for a person to clear")
        raise TenslabError(f"the robot on {port} has {', '.join(others)} latched (an emergency stop or a fault "
                           f"someone or something set); nothing was moved. Clear it on purpose, e.g. "
                           f"`tenslab estop --port {port} --clear`, then resume")
    try:
        driver.clear_latches(latches, status.estops)
    except (StaleClear, NoConditionalClear) as exc:
        folder.append(Kind.LATCH, latches=list(latches), action=f"refused: {exc}")
        raise TenslabError(f"the robot on {port}: {exc}; nothing was moved") from None
    folder.append(Kind.LATCH, latches=list(latches), action="cleared",
                  text="the firmware's watchdog tripped when the previous attempt's host went silent")


def record_poses(folder: CalibrationFolder, schedule, measurer, repeats: int, on_pose=None) -> None:
    """Read every pose the journal lacks, in order; each is journaled before the next moves."""
    done = poses_done(folder)
    todo = [b for b in range(len(schedule)) if b not in done]
    for n, b in enumerate(todo):
        started = time.monotonic()
        readings = measurer.measure(schedule.d[b][None], repeats)
        tensions = None if readings.tensions is None else readings.tensions[0]
        ground = {} if readings.ground is None else {"ground": list(readings.ground[0])}  # nodes on the floor
        folder.append(Kind.POSE, pose=b, set=schedule.sets[b], label=schedule.labels[b], d_m=schedule.d[b],
                      lengths_m=readings.lengths[0], tensions_N=tensions, seconds=time.monotonic() - started,
                      **ground)
        folder.write_manifest(poses_done=len(done) + n + 1)
        if on_pose is not None:
            on_pose(b, len(done) + n + 1, time.monotonic() - started)


def recording(folder: CalibrationFolder, robot, schedule, meta: dict):
    """The session's readings as a calibration Recording, poses in schedule order."""
    import hashlib

    from ..calibration.record import Recording
    done = poses_done(folder)
    missing = [b for b in range(len(schedule)) if b not in done]
    if missing:
        raise TenslabError(f"calibration {folder.path.name}: {len(missing)} of {len(schedule)} poses not read yet")
    n = robot.n_edges
    rows = [done[b] for b in range(len(schedule))]
    lengths = np.array([[per_edge(read, n) for read in r["lengths_m"]] for r in rows])
    has_tension = any(r.get("tensions_N") is not None for r in rows)
    tensions = (np.array([[per_edge(read, n) for read in (r.get("tensions_N") or [None] * len(r["lengths_m"]))]
                          for r in rows]) if has_tension else None)
    # the nodes touching the floor in each pose (robot file order), when the robot has ground contacts
    ground = [tuple(r["ground"]) for r in rows] if all("ground" in r for r in rows) else None
    rec = Recording(robot=robot, d=np.array(schedule.d, float), lengths=lengths, tensions=tensions,
                    sets=np.array(schedule.sets), labels=np.array(schedule.labels), meta=dict(meta), ground=ground)
    rec.sha256 = hashlib.sha256(rec.to_csv_text().encode()).hexdigest()
    return rec


def handshake_meta(folder: CalibrationFolder) -> dict:
    """The recording header's facts from the manifest (the first attempt's handshake)."""
    m = folder.manifest
    first = m.get("firmware") or {}
    meta = {"port": m.get("port", ""), "firmware_serial": first.get("serial", ""),
            "firmware_version": first.get("firmware", ""), "robot_id": first.get("serial", ""),
            "session": m["id"]}
    if m.get("conversions"):
        meta["conversions"] = json.dumps(m["conversions"], separators=(",", ":"))
    return meta


