"""Running a sweep: every (design, task) as one Dask task; each row written the moment it arrives.

Dask does the scheduling, the retries when a worker dies and the worker pool (a LocalCluster
or a lab's cluster by address); this module only submits, writes and reports. Each finished
task is one parquet file `DIR/results/<key>.parquet` (written atomically), so a killed sweep
loses nothing that finished and resumes by running the same command again: tasks whose row
says "done" are skipped, failed ones are tried again. `DIR/sweep.json` records what decides
the results (designs, tasks, accuracy); a different sweep in the same folder is refused.

Task size: one task is a whole search (greedy: ~100 relaxations, MGMC at the paper's
settings: 15,000), seconds of work against Dask's ~1 ms per task, so tasks are not batched
further (benchmarks/sweep.py measures the overhead). Inside a task the numba kernel runs on
one thread: Dask already runs one task per core.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import sys
import time
import uuid
from pathlib import Path

from ..errors import TenslabError
from ..fileio import write_atomic
from . import params as P
from . import tasks as T

RESULTS = "results"
DONE, FAILED = "done", "failed"


@dataclasses.dataclass(frozen=True)
class Job:
    """One row to compute: a design's robot and one task."""

    key: str
    design: int
    params: dict
    task: T.Task
    robot: object


def jobs(sweep) -> list[Job]:
    return [Job(f"design{i:05d}-{task.label}", i, dict(params), task, sweep.design_robot(i))
            for i, params in enumerate(sweep.designs) for task in sweep.tasks]


def execute(job: Job, accuracy: str, numba_threads: int | None = None) -> dict:
    """Run one job wherever Dask puts it; a failure is a row with its error, not an exception."""
    if numba_threads is not None:
        import numba
        numba.set_num_threads(min(numba_threads, numba.config.NUMBA_NUM_THREADS))
    t0 = time.perf_counter()
    row = _head(job)
    try:
        row.update(T.run(job.robot, job.task, accuracy, payload_kg=P.payload_of(job.params)), status=DONE, error="")
    except Exception as exc:  # any failure of one design must not stop the sweep: recorded, rerun on resume
        row.update(status=FAILED, error=f"{type(exc).__name__}: {exc}")
    row.update(seconds=time.perf_counter() - t0, worker=_worker_name())
    return row


def _head(job: Job) -> dict:
    """The columns that say which row this is: the design's parameters and the task."""
    return {"key": job.key, "design": job.design, "task": job.task.label, "kind": job.task.kind,
            "step": job.task.step, "seed": job.task.seed, **job.params}


def _worker_name() -> str:
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return f"in-process:{os.getpid()}"


# -- the results folder -----------------------------------------------------------------------
def prepare(sweep, out: Path) -> None:
    """Create DIR or check that it holds this sweep (same designs, tasks, accuracy)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / RESULTS).mkdir(exist_ok=True)
    record = out / "sweep.json"
    canonical = sweep.canonical()
    if record.exists():
        before = read_record(out)
        changed = [k for k in canonical if before.get(k) != canonical[k]]
        if changed:
            raise TenslabError(f"{out} holds another sweep (its {changed[0]} differ from {sweep.source}'s): "
                               f"give another --out, or delete the folder to start again")
    else:
        write_atomic(record, json.dumps({"name": sweep.name, "source": sweep.source, **canonical}, indent=1) + "\n")


def read_record(out: Path) -> dict:
    """DIR/sweep.json: the sweep's name, file, robot, parameters, designs, tasks and accuracy."""
    record = Path(out) / "sweep.json"
    try:
        return json.loads(record.read_text())
    except FileNotFoundError:
        raise TenslabError(f"{out}: not a sweep folder (no sweep.json; `tenslab sweep SPEC --out {out}` makes one)") from None
    except json.JSONDecodeError as exc:
        raise TenslabError(f"{record}: not valid JSON ({exc})") from None


def write_row(out: Path, row: dict) -> None:
    import pandas as pd
    buffer = io.BytesIO()
    pd.DataFrame([row]).to_parquet(buffer, index=False)
    write_atomic(out / RESULTS / f"{row['key']}.parquet", buffer.getvalue())


def read_rows(out: Path):
    """Every row written so far as one DataFrame (empty if none), sorted by key."""
    import pandas as pd
    files = sorted((Path(out) / RESULTS).glob("*.parquet"))
    if not files:
        return pd.DataFrame(columns=["key", "status"])
    return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True).sort_values("key", ignore_index=True)


def done_keys(out: Path) -> set[str]:
    rows = read_rows(out)
    return set(rows.loc[rows["status"] == DONE, "key"])


# -- running -------------------------------------------------------------------------------------
@dataclasses.dataclass
class Summary:
    total: int
    skipped: int  # done in an earlier run
    done: int = 0
    failed: int = 0
    seconds: float = 0.0
    workers: int = 0
    where: str = "in-process"

    def json(self, out: Path) -> dict:
        return {"out": str(out), "results": str(out / "results.parquet"), "tasks": self.total,
                "skipped_done_before": self.skipped, "done": self.done, "failed": self.failed,
                "seconds": self.seconds, "workers": self.workers, "scheduler": self.where}


def run_sweep(sweep, out: Path, client=None, progress: bool | None = None, stream=None) -> Summary:
    """Run every job not done yet: in this process (client None) or on the client's cluster."""
    out = Path(out)
    prepare(sweep, out)
    everything = jobs(sweep)
    finished = done_keys(out)
    todo = [j for j in everything if j.key not in finished]
    summary = Summary(total=len(everything), skipped=len(everything) - len(todo))
    bar = Progress(len(todo), summary, stream, progress)
    t0 = time.perf_counter()
    for row in (_local(todo, sweep.accuracy) if client is None else _distributed(client, todo, sweep.accuracy, summary)):
        write_row(out, row)
        if row["status"] == DONE:
            summary.done += 1
        else:
            summary.failed += 1
        bar.update()
    summary.seconds = time.perf_counter() - t0
    bar.close()
    rows = read_rows(out)
    buffer = io.BytesIO()
    rows.to_parquet(buffer, index=False)
    write_atomic(out / "results.parquet", buffer.getvalue())
    return summary


def _local(todo, accuracy):
    for job in todo:
        yield execute(job, accuracy)


def _distributed(client, todo, accuracy, summary):
    from distributed import as_completed

    from .worker import WarmKernel
    client.register_plugin(WarmKernel())
    summary.workers = len(client.scheduler_info(n_workers=-1)["workers"])
    summary.where = client.scheduler.address
    # Keys unique to this run: on a shared scheduler another sweep's "design00000-greedy-CO"
    # is another computation, and Dask would hand back its result for an equal key.
    run_id = uuid.uuid4().hex[:8]
    futures = {client.submit(execute, job, accuracy, 1, key=f"{job.key}-{run_id}", pure=False): job for job in todo}
    for future in as_completed(futures):
        job = futures[future]
        try:
            row = future.result()
        except Exception as exc:  # e.g. KilledWorker: the task's workers kept dying; recorded like a failure
            row = {**_head(job), "status": FAILED, "error": f"{type(exc).__name__}: {exc}",
                   "seconds": float("nan"), "worker": ""}
        future.release()
        yield row


class Progress:
    """Done, failed, rate and time left on stderr: redrawn in place on a terminal, else a line every 5 s."""

    def __init__(self, n: int, summary: Summary, stream=None, live: bool | None = None):
        self.n, self.summary = n, summary
        self.stream = stream or sys.stderr
        self.live = self.stream.isatty() if live is None else live
        self.t0 = self.last = time.monotonic()
        if summary.skipped:
            self.stream.write(f"sweep: {summary.skipped} of {summary.total} tasks done before, skipped\n")

    def text(self) -> str:
        s = self.summary
        count = s.done + s.failed
        elapsed = time.monotonic() - self.t0
        rate = count / elapsed if elapsed > 0 else 0.0
        left = f"{(self.n - count) / rate:.0f} s left" if rate > 0 else "time left unknown"
        return (f"sweep: {count}/{self.n} tasks ({s.done} done, {s.failed} failed), {rate:.2f} tasks/s, "
                f"{elapsed:.0f} s, {left}")

    def update(self) -> None:
        now = time.monotonic()
        if self.live:
            self.stream.write("\r\033[K" + self.text())
            self.stream.flush()
        elif now - self.last >= 5.0:
            self.stream.write(self.text() + "\n")
            self.stream.flush()
            self.last = now

    def close(self) -> None:
        if self.live:
            self.stream.write("\r\033[K")
        self.stream.write(self.text() + "\n")
        self.stream.flush()
