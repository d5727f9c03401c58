"""Recording a calibration schedule: the measurement protocol and the recording file.

A measurer is anything with ``measure(d, repeats) -> Readings``: it puts the robot in each
actuation of ``d`` [B, E] (m, commanded), lets it settle, and reads every edge ``repeats``
times. `DriverMeasurer` does it with a robot driver; `synthetic.SolverMeasurer` with the
solver and hidden parameters. The fit only ever sees a `Recording`, live or loaded from its
CSV file (format: docs/calibration.md), so a robot session can be fitted again later.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import time
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
import pandas as pd

from ..fileio import write_atomic
from .tables import DataFileError, describe_rows, nan_rows, read_columns, read_csv, text_column

if TYPE_CHECKING:
    from ..robots.model import Robot

SETS = ("fit", "holdout")


@dataclasses.dataclass
class Readings:
    lengths: np.ndarray  # [B, R, E] measured node-to-node edge lengths, m
    tensions: np.ndarray | None = None  # [B, R, E] N (from motor current; NaN where none)
    ground: list | None = None  # [B] per pose the nodes touching the floor (a tuple), None: no contact sensors


@runtime_checkable
class Measurer(Protocol):
    def measure(self, d: np.ndarray, repeats: int = 1) -> Readings: ...


class DriverMeasurer:
    """The in-robot measurer: commands each actuation through a robot driver.

    The driver (tenslab.drivers.RobotDriver) needs ``command(d, ramp_speed)`` (rate-limited
    ramp to the whole vector, returning when it is reached) and ``measure()`` returning a
    reading with ``edge_lengths`` [E] in m and, for spool edges, ``currents_mA`` [E] (or
    ``tensions`` [E] in N). Tensions are taken from the motor currents through each edge's
    present conversion *without* the driver's clipping at zero, so that the fit sees the
    reading's offset; `conversions()` says which conversions those were.
    """

    def __init__(self, driver, *, ramp_speed: float = 0.01, settle_s: float = 1.0, sleep=time.sleep):
        self.driver, self.ramp_speed, self.settle_s, self.sleep = driver, ramp_speed, settle_s, sleep

    def measure(self, d, repeats: int = 1) -> Readings:
        d = np.atleast_2d(np.asarray(d, float))
        lengths, tensions, ground = [], [], []
        for row in d:
            self.driver.command(row, ramp_speed=self.ramp_speed)
            self.sleep(self.settle_s / self._timescale())  # let the structure stop swinging before reading
            reads = [self.driver.measure() for _ in range(repeats)]
            lengths.append([_field(r, "edge_lengths", "lengths") for r in reads])
            tensions.append([self._tensions(r, len(row)) for r in reads])
            ground.append(_contacts(reads))
        tensions = np.array(tensions, float)
        return Readings(np.array(lengths, float), None if np.isnan(tensions).all() else tensions,
                        None if any(g is None for g in ground) else ground)

    def _timescale(self) -> float:
        """How much faster than the wall clock the robot's clock runs (a simulated robot's
        ``timescale=``; 1 for a real one): settle_s is the robot's time, like its ramps."""
        return float(getattr(getattr(self.driver, "link", None), "timescale", 1.0))

    def _tensions(self, reading, n_edge):
        currents = _field(reading, "currents_mA")
        out = np.full(n_edge, np.nan)
        for e, edge in enumerate(getattr(self.driver, "edges", ())):
            cal = getattr(edge, "calibration", None)
            if currents is not None and hasattr(cal, "newton_per_mA"):
                out[e] = cal.newton_per_mA * (currents[e] - cal.current_offset_mA)
        if np.isnan(out).all():
            given = _field(reading, "tensions")
            if given is not None:
                out = np.asarray(given, float)
        return out

    def conversions(self) -> list[dict] | None:
        """Each edge's conversion in use (its calibration's fields), for the recording's header."""
        edges = getattr(self.driver, "edges", None)
        if not edges or not all(dataclasses.is_dataclass(getattr(e, "calibration", None)) for e in edges):
            return None
        return [dataclasses.asdict(e.calibration) for e in edges]


def _contacts(reads) -> tuple[int, ...] | None:
    """The nodes touching the floor in most of a pose's readings (STAT gnd=), None without contact sensors."""
    seen = [getattr(getattr(r, "status", None), "ground", None) for r in reads]
    if any(g is None for g in seen):
        return None
    sets = [tuple(sorted(int(n) for n in g)) for g in seen]
    return max(set(sets), key=sets.count)


def _field(reading, *names):
    for name in names:
        value = reading.get(name) if isinstance(reading, dict) else getattr(reading, name, None)
        if value is not None:
            return np.asarray(value, float)
    return None


@dataclasses.dataclass
class Recording:
    """Measured readings of a schedule. Arrays over poses B, readings R, edges E; SI units."""

    robot: Robot
    d: np.ndarray  # [B, E] commanded actuation
    lengths: np.ndarray  # [B, R, E]
    tensions: np.ndarray | None  # [B, R, E] or None
    sets: np.ndarray  # [B] "fit" | "holdout"
    labels: np.ndarray  # [B] what each pose is ("neutral", "edge 1-5", "random 3", "policy ...")
    meta: dict = dataclasses.field(default_factory=dict)  # robot id, firmware serial, date, ...
    sha256: str = ""  # of the recording's CSV text
    ground: list | None = None  # [B] the nodes touching the floor in each pose (tuples), None: not sensed

    @property
    def mean_lengths(self) -> np.ndarray:
        return self.lengths.mean(axis=1)

    def select(self, which: str) -> np.ndarray:
        return self.sets == which

    def to_csv_text(self) -> str:
        robot = self.robot
        n_pose, n_read, n_edge = self.lengths.shape
        names = np.array(robot.edge_names())
        frame = pd.DataFrame({
            "pose": np.repeat(np.arange(n_pose), n_read * n_edge),
            "set": np.repeat(self.sets, n_read * n_edge),
            "label": np.repeat(self.labels, n_read * n_edge),
            "reading": np.tile(np.repeat(np.arange(n_read), n_edge), n_pose),
            "edge": np.tile(names, n_pose * n_read),
            "d_m": np.repeat(self.d[:, None, :], n_read, axis=1).ravel(),
            "length_m": self.lengths.ravel()})
        if self.tensions is not None:
            frame["tension_N"] = self.tensions.ravel()
        if self.ground is not None:
            frame["ground"] = np.repeat([ground_text(robot, g) for g in self.ground], n_read * n_edge)
        head = "".join(f"# {k} = {v}\n" for k, v in {"robot": robot.name, "numbering": robot.numbering,
                                                     **self.meta}.items())
        out = io.StringIO()
        frame.to_csv(out, index=False)  # shortest round-trip floats: the file is exactly what was fitted
        return head + out.getvalue()

    def save(self, path) -> str:
        """Write the CSV atomically; returns (and stores) its sha256."""
        text = self.to_csv_text()
        write_atomic(path, text)
        self.sha256 = hashlib.sha256(text.encode()).hexdigest()
        return self.sha256


def ground_text(robot, nodes) -> str:
    """The recording's `ground` cell: node labels in the robot's numbering ("1 5 9"), "none" if no node touches."""
    return " ".join(str(robot.label(int(n))) for n in nodes) or "none"


def record(robot, schedule, measurer: Measurer, repeats: int = 5, meta: dict | None = None) -> Recording:
    """Run `schedule` on `measurer` (fit poses and held-out poses alike)."""
    readings = measurer.measure(schedule.d, repeats)
    rec = Recording(robot=robot, d=np.array(schedule.d, float), lengths=readings.lengths,
                    tensions=readings.tensions, sets=np.array(schedule.sets), labels=np.array(schedule.labels),
                    meta=dict(meta or {}), ground=getattr(readings, "ground", None))
    rec.sha256 = hashlib.sha256(rec.to_csv_text().encode()).hexdigest()
    return rec


# -- loading -------------------------------------------------------------------------------

def _header_meta(path: Path) -> dict:
    meta = {}
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if not line.startswith("#"):
                break
            key, sep, value = line[1:].partition("=")
            if sep:
                meta[key.strip()] = value.strip()
    return meta


def load_recording(path, robot) -> Recording:
    """Read a recording CSV (docs/calibration.md); DataFileError names the row or column."""
    path = Path(path)
    frame = read_csv(path)
    meta = _header_meta(path)
    if meta.get("robot", robot.name) != robot.name:
        raise DataFileError(f"{path}: recorded on robot {meta['robot']!r}, not {robot.name!r}")
    numbering = meta.pop("numbering", robot.numbering)
    meta.pop("robot", None)
    cols = read_columns(path, {"d": "length", "length": "length", "tension": "force"},
                        optional=("tension",), frame=frame)
    rows = nan_rows(cols["d"])
    if rows:
        raise DataFileError(f"{path}: column 'd' is empty, NaN or infinite in data rows {describe_rows(rows)}; "
                            f"every reading needs the commanded d (an empty length means: no length sensor)")
    edge_text = text_column(path, frame, "edge")
    try:
        edge = np.array([robot.parse_edge(t, numbering) for t in edge_text])
    except Exception as exc:
        raise DataFileError(f"{path}: column 'edge': {exc}") from None
    pose = _int_column(path, frame, "pose")
    reading = _int_column(path, frame, "reading")
    sets = text_column(path, frame, "set")
    unknown = sorted(set(sets) - set(SETS))
    if unknown:
        raise DataFileError(f"{path}: column 'set': {unknown[0]!r} is not one of {', '.join(SETS)}")
    labels = text_column(path, frame, "label", required=False)
    ground = _ground_column(path, frame, robot, numbering)
    return _assemble(path, robot, pose, reading, edge, sets, labels, cols, meta, ground)


def _ground_column(path, frame, robot, numbering):
    """The optional `ground` column as a node-index tuple per data row, or None."""
    texts = text_column(path, frame, "ground", required=False)
    if texts is None:
        return None
    parsed = {}
    for row, text in enumerate(texts):
        if text not in parsed:
            try:
                parsed[text] = () if text == "none" else tuple(robot.node(int(v), numbering) for v in text.split())
            except Exception as exc:  # noqa: BLE001 (a label that is no number, or no node of the robot)
                raise DataFileError(f"{path}: column 'ground', data row {row + 1}: {text!r} is not node labels "
                                    f"of {robot.name!r} separated by spaces (or 'none'): {exc}") from None
    return [parsed[t] for t in texts]


def _int_column(path, frame, name):
    values = pd.to_numeric(pd.Series(text_column(path, frame, name)), errors="coerce")
    if values.isna().any() or (values % 1 != 0).any():
        row = int(np.flatnonzero((values.isna() | (values % 1 != 0)).to_numpy())[0])
        raise DataFileError(f"{path}: column '{name}', data row {row + 1}: not an integer")
    return values.to_numpy(dtype=int)


def _assemble(path, robot, pose, reading, edge, sets, labels, cols, meta, ground=None) -> Recording:
    poses, pose_idx = np.unique(pose, return_inverse=True)
    reads, read_idx = np.unique(reading, return_inverse=True)
    shape = (len(poses), len(reads), robot.n_edges)
    count = np.zeros(shape, int)
    np.add.at(count, (pose_idx, read_idx, edge), 1)
    if (count != 1).any():
        b, r, e = np.argwhere(count != 1)[0]
        what = "missing" if count[b, r, e] == 0 else "given more than once"
        raise DataFileError(f"{path}: pose {poses[b]}, reading {reads[r]}, edge {robot.edge_name(e)} is {what} "
                            f"(every pose needs every edge read the same number of times)")
    lengths = np.empty(shape)
    lengths[pose_idx, read_idx, edge] = cols["length"]
    d_all = np.empty(shape)
    d_all[pose_idx, read_idx, edge] = cols["d"]
    if np.ptp(d_all, axis=1).max() > 1e-9:
        b = int(np.argmax(np.ptp(d_all, axis=1).max(axis=1)))
        raise DataFileError(f"{path}: pose {poses[b]}: the commanded d differs between readings")
    tensions = None
    if cols["tension"] is not None and np.isfinite(cols["tension"]).any():
        tensions = np.full(shape, np.nan)
        tensions[pose_idx, read_idx, edge] = cols["tension"]
    first = np.unique(pose_idx, return_index=True)[1]
    pose_sets = np.empty(len(poses), object)
    pose_sets[pose_idx] = sets
    if any(len(set(sets[pose_idx == b])) > 1 for b in range(len(poses))):
        raise DataFileError(f"{path}: a pose is listed in more than one set")
    pose_ground = None
    if ground is not None:
        pose_ground = [ground[i] for i in first]
        if any(ground[i] != pose_ground[pose_idx[i]] for i in range(len(ground))):
            raise DataFileError(f"{path}: column 'ground': the nodes touching the floor differ between rows of a pose")
    return Recording(robot=robot, d=d_all[:, 0, :], lengths=lengths, tensions=tensions, ground=pose_ground,
                     sets=pose_sets.astype(str),
                     labels=(labels[first] if labels is not None else np.array([f"pose {p}" for p in poses])),
                     meta=meta, sha256=hashlib.sha256(path.read_bytes()).hexdigest())
