"""Helpers of the runner tests: small fast experiments, a recording reader, the sim's URLs."""

from __future__ import annotations

import itertools
import re
import textwrap
from pathlib import Path

import numpy as np

_names = itertools.count(1)


def sim_url(speed=0.2, **options) -> str:
    """A fresh simulated six-rod (its own name: no state shared with other tests).

    Its watchdog is 10 s unless given: a loaded 2-core machine has stalled the host past the
    real robot's 1 s (a runner test that means to trip it says watchdog= itself)."""
    options.setdefault("watchdog", 10)
    extra = "".join(f"&{k}={v}" for k, v in options.items())
    return f"sim://six-rod?seed=1&speed={speed}{extra}&name=runner-test-{next(_names)}"


def experiment_text(port: str, steps: str = 'policy = "table2-mgmc-co"', *, hold=0.1, poll=0.02, tol=0.005,
                    timeout=5.0, retries=3, source="firmware", extra="") -> str:
    """A fast Table 3 style experiment (short settle) on `port`."""
    return textwrap.dedent(f"""\
        [experiment]
        name = "test"
        robot = "six-rod"
        port = "{port}"

        [motion]
        ramp_speed_m_per_s = 0.2

        [settle]
        tolerance_m = {tol}
        hold_s = {hold}
        timeout_s = {timeout}
        poll_s = {poll}

        [measure]
        source = "{source}"

        [faults]
        retries = {retries}
        {extra}
        """) + "".join(f"\n[[steps]]\n{textwrap.dedent(s)}\n" for s in ([steps] if isinstance(steps, str) else steps))


def write_experiment(tmp_path: Path, text: str, name="test.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def recording_scalars(path) -> dict[str, np.ndarray]:
    """{entity path: [[journal seq, value], ...] of its Scalars}, read back with rerun's own reader."""
    from rerun.chunk import RrdReader
    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        seqs = batch.column("journal").to_pylist()
        values = batch.column("Scalars:scalars").to_pylist()
        out.setdefault(chunk.entity_path, []).extend((q, v[0]) for q, v in zip(seqs, values) if v)
    return {k: np.array(sorted(v)) for k, v in out.items()}


def recording_values(path, entity: str, column: str) -> list:
    """(journal seq, value) of everything logged to one component of one entity, in journal order."""
    from rerun.chunk import RrdReader
    out = []
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        if chunk.entity_path == entity and column in batch.schema.names and "journal" in batch.schema.names:
            out += zip(batch.column("journal").to_pylist(), batch.column(column).to_pylist())
    return sorted(out, key=lambda p: p[0])


def recording_entities(path) -> dict[str, set]:
    """{entity path: set of component columns} of a recording."""
    from rerun.chunk import RrdReader
    out: dict[str, set] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        out.setdefault(chunk.entity_path, set()).update(chunk.to_record_batch().schema.names)
    return out


def report_rows(report: str) -> dict[str, list[float]]:
    """edge -> the numbers of its row in a report's first Table-3 style table (NaN for "-")."""
    rows = {}
    for line in report.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) >= 3 and cells[0].count("-") == 1 and cells[0].replace("-", "").isdigit():
            if cells[0] in rows:
                break
            rows[cells[0]] = [float(c) if c not in ("-", "") else np.nan for c in cells[1:]]
    return rows


def until_samples(child, n):
    """Read a `tenslab run` child's stderr (TENSLAB_TRACE on) until its journal has n samples:
    the run is under way, reading the robot. AssertionError with what it said if it ends first."""
    seen, said = 0, []
    for line in child.stderr:
        if re.match(r"tenslab-trace: journal seq=\d+ kind=sample", line):
            seen += 1
            if seen >= n:
                return
        elif not line.startswith("tenslab-trace"):
            said.append(line.strip())
    raise AssertionError(f"the run ended early (exit {child.wait()}): {' | '.join(said)[-500:]}")


class At:
    """A progress sink that calls `action` once, at the first settle sample of `stage`."""

    def __init__(self, stage, action):
        self.stage, self.action, self.fired = stage, action, False

    def handle(self, r):
        if not self.fired and r["kind"] == "sample" and r.get("stage") == self.stage and r.get("phase") == "settle":
            self.fired = True
            self.action()
