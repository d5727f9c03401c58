"""Run folders (docs/run-folder.md): the manifest, the crash-safe journal, the samples table.

    runs/<id>/manifest.json    what ran and how it ended; rewritten atomically at every stage
    runs/<id>/journal.jsonl    one JSON record a line (samples, predictions, events), each
                               flushed and fsync'd before the run goes on: a crash loses nothing
                               recorded before it
    runs/<id>/samples.parquet  the journal's samples, one row per edge per sample (at the end)
    runs/<id>/experiment.toml  the experiment file as it was run (what --resume runs)
    runs/<id>/report.md, recording.rrd   written by report.py and dashboard.py

While a run is written its process holds an exclusive lock on the folder. A folder whose
manifest says "running" but whose lock is free belongs to a process that died (SIGKILL,
power loss): opening it marks it "interrupted" where it stopped, so it can be resumed; or,
if the journal already ends with `run_end` (the process died during the finishing writes),
finishes those writes from the journal and gives the run the status `run_end` says.

A folder that cannot be read as a run (not UTF-8, a corrupt journal line, keys missing) is
a `RunFolderError` naming the file and what is wrong; `list_runs` lists it as damaged.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from ..checks import show
from ..fileio import exists, fsync_dir, write_atomic
from ..runname import RUN_NAME_CHARS, RunFolderError, check_run_name  # noqa: F401 (re-exported)
from .records import BadRecord, Kind, new_record, of_kind, parse_line

FORMAT, FORMAT_VERSION = "tenslab-run", 1
MANIFEST, JOURNAL, SAMPLES = "manifest.json", "journal.jsonl", "samples.parquet"
REPORT, RECORDING, EXPERIMENT = "report.md", "recording.rrd", "experiment.toml"
LOCK = ".lock"
# Space set aside while the journal is open and given back just before the run's end is written,
# so that a run stopped by a full disk can still journal why (a .tmp: a killed run's is removed)
RESERVE, RESERVE_BYTES = ".end-reserve.tmp", 64 * 1024
RUNNING, COMPLETED, INTERRUPTED, FAILED = "running", "completed", "interrupted", "failed"
DAMAGED = "damaged"  # listed by list_runs: a folder that cannot be read as a run (the reason says why)
DERIVED = (SAMPLES, REPORT, RECORDING)  # rebuilt from the journal; written before the manifest says how the run ended
PER_EDGE = ("commanded_m", "actuator_m", "predicted_m", "measured_m", "error_percent", "tension_N",
            "predicted_tension_N")
# a sample's IMU reading (docs/protocol.md "IMU"): journal field -> its columns (NaN without an IMU)
IMU_COLUMNS = {"imu_quaternion": ("imu_qw", "imu_qx", "imu_qy", "imu_qz"),
               "imu_specific_force_m_per_s2": ("imu_fx_m_per_s2", "imu_fy_m_per_s2", "imu_fz_m_per_s2")}
SAMPLE_FIELDS = ("seq", "attempt", "t", "elapsed_s", "unit", "step", "repeat", "sub", "part", "stage", "phase",
                 "poll", "policy", "source", "settled")
TRACE = "TENSLAB_TRACE"  # set to 1: every durable journal append is echoed to stderr (tests, debugging)


class RunWriteError(RunFolderError):
    """The run folder cannot be written (disk full, read-only): the run stops safely, saying so."""


def disk_message(path, exc: OSError) -> str:
    """One line for a file that cannot be written: "disk full" said as such (ENOSPC, EDQUOT)."""
    import errno
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"disk full: cannot write {path}"
    return f"cannot write {path}: {exc.strerror or exc}"


def trace(text: str) -> None:
    """With $TENSLAB_TRACE set, say on stderr what was made durable (tests time their kills by it)."""
    if os.environ.get(TRACE):
        print(f"tenslab-trace: {text}", file=sys.stderr, flush=True)


def default_runs_dir() -> Path:
    return Path(os.environ.get("TENSLAB_RUNS", "runs"))


def now_iso() -> str:
    return datetime.datetime.now(datetime.timezone.utc).astimezone().isoformat(timespec="milliseconds")


def jsonable(value):
    """numpy -> lists, NaN -> null (JSON has no NaN), recursively."""
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (float, np.floating)):
        return None if not math.isfinite(value) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def per_edge(values, n: int) -> np.ndarray:
    """A journal array (nulls for NaN) or None -> [n] float array."""
    if values is None:
        return np.full(n, np.nan)
    return np.array([np.nan if v is None else v for v in values], dtype=float)


class RunFolder:
    # what kind of folder: a subclass keeps its own (a calibration session, runner/calibration.py)
    FORMAT, DEFINITION = FORMAT, EXPERIMENT

    def __init__(self, path: Path, manifest: dict):
        self.path = Path(path)
        self.manifest = manifest
        self._lock_fd: int | None = None
        self._journal = None
        self._seq = 0

    # -- creating and opening ----------------------------------------------------------
    @classmethod
    def create(cls, runs_dir: Path, name: str, manifest: dict, experiment_text: str) -> "RunFolder":
        runs_dir = Path(runs_dir)
        check_run_name(name)
        try:
            runs_dir.mkdir(parents=True, exist_ok=True)
            stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
            for n in range(1, 1000):
                path = runs_dir / (f"{stamp}-{name}" + (f"-{n}" if n > 1 else ""))
                try:
                    path.mkdir()
                    break
                except FileExistsError:
                    continue
            else:
                raise RunFolderError(f"{runs_dir}: cannot make a new run folder for {name!r}")
            fsync_dir(runs_dir)
            run = cls(path, {"format": cls.FORMAT, "format_version": FORMAT_VERSION, "id": path.name, **manifest})
            run.acquire()
            write_atomic(path / cls.DEFINITION, experiment_text)
            run.write_manifest()
        except OSError as exc:
            raise RunFolderError(f"runs folder {runs_dir}: {disk_message(exc.filename or runs_dir, exc)}") from None
        return run

    @classmethod
    def open(cls, spec: str | Path, runs_dir: Path | None = None) -> "RunFolder":
        """A run folder by path or by id (its folder name in `runs_dir`); marks dead runs interrupted."""
        path = Path(spec)
        if not exists(path / MANIFEST) and runs_dir is not None and exists(Path(runs_dir) / str(spec)):
            path = Path(runs_dir) / str(spec)
        if not exists(path / MANIFEST):  # (also a name too long for a file: not an OSError)
            raise RunFolderError(f"{show(str(spec))}: not a run folder (no {MANIFEST}"
                                 + (f"; runs are in {runs_dir}" if runs_dir else "") + ")")
        try:
            manifest = json.loads((path / MANIFEST).read_text(encoding="utf-8"))
        except (FileNotFoundError, NotADirectoryError):
            raise RunFolderError(f"{show(str(spec))}: not a run folder (no {MANIFEST}"
                                 + (f"; runs are in {runs_dir}" if runs_dir else "") + ")") from None
        except UnicodeDecodeError as exc:
            raise RunFolderError(f"{path / MANIFEST}: not UTF-8 text (byte {exc.start}): damaged") from None
        except json.JSONDecodeError as exc:
            raise RunFolderError(f"{path / MANIFEST}: not valid JSON: {exc}") from None
        except OSError as exc:
            raise RunFolderError(f"{path / MANIFEST}: cannot read: {exc.strerror or exc}") from None
        if not isinstance(manifest, dict) or manifest.get("format") != cls.FORMAT:
            raise RunFolderError(f"{path / MANIFEST}: not a {cls.FORMAT.replace('-', ' ')} manifest")
        run = cls(path, manifest)
        run.reconcile()
        run.check_journal()
        return run

    def check_journal(self) -> None:
        """RunFolderError saying what is missing when the journal holds less than the manifest
        says was written (cut or torn after the run ended): never listed or reported as if whole."""
        if self.status == RUNNING:
            return
        records = self.records()
        have = records[-1].get("seq", 0) if records else 0
        want = self.manifest.get("last_seq", 0)
        done = len({r.get("unit") for r in records if r.get("kind") == Kind.UNIT_DONE})
        said = self.manifest.get("units_done") or 0
        missing = ([f"records {have + 1}..{want}"] if have < want else []) + \
            ([f"{said - done} of the {said} steps the manifest says were done"] if done < said else [])
        if missing:
            raise RunFolderError(f"{self.path / JOURNAL}: {' and '.join(missing)} missing (the journal holds "
                                 f"records 1..{have}: cut or torn after the run ended); its samples and report "
                                 f"cannot be rebuilt from it")

    def need(self, *keys: str) -> None:
        """RunFolderError naming the first of `keys` the manifest lacks (a damaged or hand-edited file)."""
        for key in keys:
            if key not in self.manifest:
                raise RunFolderError(f"{self.path / MANIFEST}: key '{key}' is missing: damaged run folder")

    def reconcile(self) -> None:
        """A run left "running" by a process that is gone becomes "interrupted" (where it stopped)."""
        if self.manifest.get("status") != RUNNING or self._lock_fd is not None:
            return
        try:
            if not self.try_acquire():
                return  # its process is alive and writing
        except OSError as exc:  # e.g. a read-only mount: the lock cannot even be opened
            raise RunFolderError(f"{self.path}: left \"running\" and cannot be checked: cannot open its lock "
                                 f"{LOCK}: {exc.strerror or exc}") from None
        try:
            last = self.records()[-1:] or [{}]
            if last[0].get("kind") == Kind.RUN_END:  # died during the finishing writes: finish them
                from .session import finish_from_journal
                finish_from_journal(self, last[0])
                return
            self.manifest["status"] = INTERRUPTED
            self.manifest["reason"] = ("the run's process ended without closing the run (killed or crashed); "
                                       "every record up to the last one in the journal was kept")
            self.manifest["stopped"] = last[0].get("time") or now_iso()
            self.manifest["last_seq"] = last[0].get("seq", 0)
            self._close_attempt(INTERRUPTED, self.manifest["reason"])
            self.write_manifest()
        finally:
            self.release()

    # -- the lock ------------------------------------------------------------------------
    def try_acquire(self) -> bool:
        import fcntl
        fd = os.open(self.path / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return False
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd
        self._remove_temporaries()
        return True

    def _remove_temporaries(self) -> None:
        """Temporary files of atomic writes a killed process left behind (only the lock holder may)."""
        for tmp in self.path.glob(".*.tmp"):
            try:
                tmp.unlink()
            except OSError:
                pass

    def acquire(self) -> None:
        if not self.try_acquire():
            pid = (self.path / LOCK).read_text().strip() or "?"
            raise RunFolderError(f"run {self.path.name} is being written by another process (pid {pid})")

    def release(self) -> None:
        if self._journal is not None:
            self._journal.close()
            self._journal = None
            self.free_reserve()
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the file drops the flock
            self._lock_fd = None

    # -- manifest ------------------------------------------------------------------------
    def write_manifest(self, **changes) -> None:
        self.manifest.update(jsonable(changes))
        try:
            write_atomic(self.path / MANIFEST, json.dumps(self.manifest, indent=1) + "\n")
        except OSError as exc:
            raise RunWriteError(disk_message(self.path / MANIFEST, exc)) from None

    @property
    def status(self) -> str:
        return self.manifest.get("status", "?")

    def start_attempt(self, **info) -> int:
        attempts = self.manifest.setdefault("attempts", [])
        attempts.append({"started": now_iso(), "stopped": None, "status": RUNNING, **jsonable(info)})
        self.write_manifest(status=RUNNING, reason=None, stopped=None)
        return len(attempts)

    def finish(self, status: str, reason: str | None = None, **changes) -> None:
        self.conclude(status, reason, **changes)
        self.write_manifest()

    def conclude(self, status: str, reason: str | None = None, stopped: str | None = None, **changes) -> None:
        """How the run ended, in memory only: the manifest is written after the derived files."""
        self._close_attempt(status, reason)
        # the journal's length, so that a journal cut later is found out (check_journal)
        changes.setdefault("last_seq", max(self._seq, self.manifest.get("last_seq", 0)))
        self.manifest.update(jsonable({"status": status, "reason": reason, "stopped": stopped or now_iso(),
                                       **changes}))

    def _close_attempt(self, status, reason) -> None:
        attempts = self.manifest.get("attempts") or []
        if attempts and attempts[-1].get("status") == RUNNING:
            attempts[-1].update(stopped=now_iso(), status=status, reason=reason)

    # -- journal -------------------------------------------------------------------------
    @property
    def journal_open(self) -> bool:
        """Is the journal open for appending (open_journal() was called, release() not yet)?"""
        return self._journal is not None

    def open_journal(self) -> None:
        """Open the journal for appending (repairing a line torn by a crash) and continue its numbering."""
        path = self.path / JOURNAL
        torn = _truncate_torn_line(path)
        records = self.records()
        self._seq = records[-1]["seq"] if records else 0
        self._journal = open(path, "ab", buffering=0)  # each record one os.write, so a failed one can be undone
        self._reserve()
        if torn:
            self.append(Kind.JOURNAL_REPAIRED, bytes_dropped=torn,
                        text=f"dropped a torn last line of {torn} bytes left by a crash")

    def _reserve(self) -> None:
        try:
            fd = os.open(self.path / RESERVE, os.O_WRONLY | os.O_CREAT, 0o600)
            try:
                os.posix_fallocate(fd, 0, RESERVE_BYTES)
            finally:
                os.close(fd)
        except (OSError, AttributeError):  # full already, or no fallocate: the journal's writes say so
            pass

    def free_reserve(self) -> None:
        """Give back the space set aside for the run's end: call just before writing it."""
        try:
            os.unlink(self.path / RESERVE)
        except OSError:
            pass

    def append(self, kind: str, **fields) -> dict:
        """Write one record and make it durable (flush + fsync) before returning it."""
        record = new_record(self._seq + 1, kind, {"time": now_iso(), **jsonable(fields)})
        line = (json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n").encode()
        fd = self._journal.fileno()
        size = os.fstat(fd).st_size
        try:
            view = memoryview(line)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        except OSError as exc:  # disk full: cut what part of the line got written, so the journal stays whole
            try:
                os.ftruncate(fd, size)
            except OSError:
                pass
            raise RunWriteError(disk_message(self.path / JOURNAL, exc)) from None
        self._seq += 1
        trace(f"journal seq={self._seq} kind={kind}")
        return record

    def records(self) -> list[dict]:
        """Every complete record of the journal (a torn last line, left by a crash, is skipped)."""
        path = self.path / JOURNAL
        if not path.exists():
            return []
        out = []
        try:
            with open(path, "rb") as f:
                for number, raw in enumerate(f, start=1):
                    if not raw.endswith(b"\n"):
                        break  # torn by a crash mid-write: never acknowledged, so nothing was lost
                    out.append(_record(raw, path, number))
        except OSError as exc:
            raise RunFolderError(f"{path}: cannot read: {exc.strerror or exc}") from None
        return out

    # -- samples -------------------------------------------------------------------------
    def samples(self, records: list[dict] | None = None):
        """The samples as a pandas DataFrame, one row per edge per sample (from the journal)."""
        self.need("edges")
        return samples_frame(self.records() if records is None else records, self.manifest["edges"])

    def compact(self, records: list[dict] | None = None) -> Path:
        """Write samples.parquet from the journal (atomically); the journal stays as the record."""
        return write_atomic(self.path / SAMPLES, self.samples(records).to_parquet(None, index=False))


def _record(raw: bytes, path: Path, number: int) -> dict:
    """One complete journal line; a damaged one is a RunFolderError naming the file and line."""
    try:
        return parse_line(raw)
    except BadRecord as exc:
        raise RunFolderError(f"{path}: line {number} {exc.why}: damaged journal") from None


def samples_frame(records: list[dict], edges: list[str]):
    import pandas as pd
    samples = list(of_kind(records, Kind.SAMPLE))
    n, m = len(edges), len(samples)
    columns = {name: np.repeat(np.array([s.get(name) for s in samples], dtype=object), n)
               for name in SAMPLE_FIELDS}
    columns["edge"] = np.tile(np.array(edges, dtype=object), m)
    columns["edge_index"] = np.tile(np.arange(n), m)
    for name in PER_EDGE:
        columns[name] = (np.concatenate([per_edge(s.get(name), n) for s in samples]) if m
                         else np.zeros(0))
    for field, names in IMU_COLUMNS.items():  # one reading a sample: the same on every edge's row
        values = np.array([per_edge(s.get(field), len(names)) for s in samples]).reshape(m, len(names))
        for k, name in enumerate(names):
            columns[name] = np.repeat(values[:, k], n)
    frame = pd.DataFrame(columns)
    types = {"seq": "int64", "attempt": "int64", "t": "float64", "elapsed_s": "float64", "step": "int64",
             "repeat": "int64", "sub": "int64", "part": "int64", "poll": "int64", "settled": "boolean"}
    return frame.astype({k: v for k, v in types.items() if k in frame})


def _truncate_torn_line(path: Path) -> int:
    """Cut a last line without its newline (a crash mid-write); returns the bytes dropped."""
    if not path.exists():
        return 0
    with open(path, "rb+") as f:
        data = f.read()
        if not data or data.endswith(b"\n"):
            return 0
        keep = data.rfind(b"\n") + 1
        f.truncate(keep)
        f.flush()
        os.fsync(f.fileno())
        return len(data) - keep


class DamagedRun:
    """A folder with a manifest that cannot be read as a run: listed with the reason, never opened."""

    status = DAMAGED

    def __init__(self, path: Path, reason: str):
        self.path, self.reason = Path(path), reason
        self.manifest: dict = {}


def list_runs(runs_dir: Path) -> list[RunFolder | DamagedRun]:
    """Every run folder in `runs_dir`, oldest first (dead "running" runs are marked interrupted);
    a damaged one is a DamagedRun with the reason, and the rest are still listed."""
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        return []
    out = []
    for path in sorted(runs_dir.iterdir()):
        if (path / MANIFEST).exists():
            try:
                run = RunFolder.open(path)
                run.need("experiment", "edges")  # what the listing, report and resume cannot do without
                run.records()  # every complete line a record: a damaged journal is said here, not at resume
                out.append(run)
            except RunFolderError as exc:
                out.append(DamagedRun(path, str(exc)))
    return out

