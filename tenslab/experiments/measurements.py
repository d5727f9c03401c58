"""Measurements from files: edge lengths typed in by hand, or node positions from motion capture.

Both are CSV (docs/experiment-format.md, "Measurement files"). A row may say which step
(1-based, as the experiment's [[steps]]), part (1-based policy of a chain) and stage
(rest, deformation, recovery) it was taken at; a missing column means "any": the paper's
Table 3 (columns edge, measured_cm) is the deformation of every step.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np

from ..errors import TenslabError
from .schema import MEASURED_STAGES

KEY_COLUMNS = ("step", "part", "stage")
COLUMNS = {"manual": ("edge", "measured_cm"), "mocap": ("node", "x_m", "y_m", "z_m")}
REFERENCE_COLUMNS = ("simulated_cm", "measured_cm")


@dataclasses.dataclass(frozen=True)
class Measurements:
    kind: str  # "manual" or "mocap"
    source: str
    lengths: dict  # (step | None, part | None, stage) -> [n_edges] m, NaN where not measured
    positions: dict  # same keys -> [n_nodes, 3] m (mocap only)

    def lookup(self, step: int, part: int, stage: str):
        """(lengths [E], positions [N, 3] or None) measured at this point of the run, or None."""
        for key in ((step, part, stage), (step, None, stage), (None, part, stage), (None, None, stage)):
            if key in self.lengths:
                return self.lengths[key], self.positions.get(key)
        return None


def load_measurements(kind: str, path: Path, robot, numbering=None) -> Measurements:
    rows = _read(path, COLUMNS[kind])
    groups: dict = {}
    for line, row in rows:
        groups.setdefault(_key(row, path, line), []).append((line, row))
    if kind == "manual":
        lengths = {key: _lengths(items, robot, numbering, path) for key, items in groups.items()}
        return Measurements(kind, str(path), lengths, {})
    positions = {key: _positions(items, robot, numbering, path) for key, items in groups.items()}
    edges = robot.edges
    lengths = {key: np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1) for key, x in positions.items()}
    return Measurements(kind, str(path), lengths, positions)


def _read(path: Path, need) -> list[tuple[int, dict]]:
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            columns = reader.fieldnames or []
    except OSError as exc:
        raise TenslabError(f"{path}: cannot read: {exc.strerror}") from None
    missing = [c for c in need if c not in columns]
    if missing or not rows:
        raise TenslabError(f"{path}: needs columns {', '.join(need)} (optional: {', '.join(KEY_COLUMNS)}) "
                           f"and at least one row; found columns {', '.join(columns) or 'none'}")
    return list(enumerate(rows, start=2))


def _key(row, path, line):
    def number(name):
        text = (row.get(name) or "").strip()
        if not text:
            return None
        if not text.isdigit() or int(text) < 1:
            raise TenslabError(f"{path}, line {line}: column '{name}': {text!r} is not a number >= 1")
        return int(text)

    stage = (row.get("stage") or "").strip() or "deformation"
    if stage not in MEASURED_STAGES:
        raise TenslabError(f"{path}, line {line}: column 'stage': {stage!r} is not one of "
                           f"{', '.join(MEASURED_STAGES)}")
    return number("step"), number("part"), stage


def _number(row, column, path, line) -> float:
    try:
        value = float(row[column])
    except (TypeError, ValueError):
        raise TenslabError(f"{path}, line {line}: column '{column}': {row[column]!r} is not a number") from None
    if not np.isfinite(value):
        raise TenslabError(f"{path}, line {line}: column '{column}': {value} is not finite")
    return value


def _lengths(items, robot, numbering, path) -> np.ndarray:
    out = np.full(robot.n_edges, np.nan)
    for line, row in items:
        try:
            e = robot.parse_edge(row["edge"], numbering)
        except TenslabError as exc:
            raise TenslabError(f"{path}, line {line}: column 'edge': {exc}") from None
        if not np.isnan(out[e]):
            raise TenslabError(f"{path}, line {line}: edge {row['edge']} is given twice for the same step")
        value = _number(row, "measured_cm", path, line)
        if value <= 0:
            raise TenslabError(f"{path}, line {line}: column 'measured_cm': {value} is not a positive length")
        out[e] = value / 100.0
    return out


def _positions(items, robot, numbering, path) -> np.ndarray:
    out = np.full((robot.n_nodes, 3), np.nan)
    for line, row in items:
        text = (row["node"] or "").strip()
        if not text.isdigit():
            raise TenslabError(f"{path}, line {line}: column 'node': {text!r} is not a node label")
        try:
            n = robot.node(int(text), numbering)
        except TenslabError as exc:
            raise TenslabError(f"{path}, line {line}: column 'node': {exc}") from None
        out[n] = [_number(row, c, path, line) for c in ("x_m", "y_m", "z_m")]
    missing = [robot.label(n, numbering) for n in range(robot.n_nodes) if np.isnan(out[n, 0])]
    if missing:
        line = items[0][0]
        raise TenslabError(f"{path}, line {line}: the positions from this line on lack node(s) "
                           f"{', '.join(map(str, missing))}: a mocap frame needs every node")
    return out


def load_reference(path: Path, robot, numbering=None) -> dict:
    """{edge name: {"simulated_cm": .., "measured_cm": ..}} of a Table-3 style CSV (either column may be absent)."""
    rows = _read(path, ("edge",))
    out = {}
    for line, row in rows:
        try:
            name = robot.edge_name(robot.parse_edge(row["edge"], numbering), numbering)
        except TenslabError as exc:
            raise TenslabError(f"{path}, line {line}: column 'edge': {exc}") from None
        out[name] = {c: _number(row, c, path, line) for c in REFERENCE_COLUMNS if (row.get(c) or "").strip()}
    return out
