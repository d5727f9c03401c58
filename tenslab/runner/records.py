"""The journal's record kinds and the fields each carries, written and read here only.

A run folder's journal (docs/run-folder.md) and a calibration session's are JSON lines, one
record a line: {"seq": n, "kind": ..., "time": ..., fields...}. `Kind` names every kind (a
`str` enum, so a record read back from JSON compares equal to its member and the bytes on
disk are the same as before the enum existed); `REQUIRED` is the schema: the fields a
record of a kind must carry when written. Readers (report, dashboard, progress, resume,
the calibration session) match kinds with `Kind` members and pick records with `of_kind`.
"""

from __future__ import annotations

import enum
import json
from typing import Iterable, Iterator


class Kind(enum.StrEnum):
    # a run (runner/session.py, runner/executor.py)
    RUN_START = "run_start"
    RUN_END = "run_end"
    UNIT_START = "unit_start"
    UNIT_DONE = "unit_done"
    STAGE = "stage"
    PREDICTION = "prediction"
    COMMAND = "command"
    SETTLED = "settled"
    SAMPLE = "sample"
    COMPARISON = "comparison"
    EVENT = "event"
    FAULT = "fault"
    LINK = "link"
    STOPPED = "stopped"
    SINK_FAILED = "sink_failed"
    ROBOT_LATCH = "robot_latch"
    STANCE = "stance"
    WRONG_BASE = "wrong_base"
    LANDING = "landing"
    JOURNAL_REPAIRED = "journal_repaired"
    # a calibration session (runner/calibration.py, cli/calibrate_cmd.py)
    SESSION_START = "session_start"
    SESSION_END = "session_end"
    POSE = "pose"
    LATCH = "latch"  # written by sessions before the one session engine (now robot_latch, as a run); still read
    FIT = "fit"


_WHERE = ("unit", "stage", "part")  # the step, stage and policy of the chain a record belongs to

REQUIRED: dict[Kind, tuple[str, ...]] = {
    Kind.RUN_START: ("attempt", "resumed", "done", "port", "firmware"),
    Kind.RUN_END: ("status", "reason"),
    Kind.UNIT_START: ("unit", "index", "step", "repeat", "sub", "name", "parts", "recover"),
    Kind.UNIT_DONE: ("unit", "index"),
    Kind.STAGE: _WHERE + ("policy",),
    Kind.PREDICTION: _WHERE + ("policy", "d_m", "positions_m", "lengths_m", "tensions_N", "converged", "message"),
    Kind.COMMAND: _WHERE + ("d_m", "ramp_speed_m_per_s", "seconds"),
    Kind.SETTLED: _WHERE + ("settled", "seconds", "spread_m"),
    Kind.SAMPLE: _WHERE + ("attempt", "elapsed_s", "step", "repeat", "sub", "phase", "poll", "policy", "source",
                           "settled", "predicted_m", "measured_m", "error_percent"),
    Kind.COMPARISON: _WHERE + ("policy", "source", "predicted_m", "measured_m", "error_percent", "settled",
                               "n_edges", "max_percent", "mean_percent", "rms_percent"),
    Kind.EVENT: _WHERE + ("policy", "text", "data"),
    Kind.FAULT: _WHERE + ("poll", "action", "error", "message", "in_a_row", "outcome"),
    Kind.LINK: _WHERE + ("poll", "action", "changes", "text"),
    Kind.STOPPED: ("reason", "safe_state"),
    Kind.SINK_FAILED: ("sink", "error", "text"),
    Kind.STANCE: _WHERE + ("poll", "nodes", "centre_m", "travelled_m", "positions_m"),
    Kind.WRONG_BASE: _WHERE + ("policy", "expected", "expected_kind", "actual", "actual_kind", "action", "text"),
    Kind.LANDING: _WHERE + ("policy", "predicted", "predicted_by", "reached", "reached_kind", "reached_by", "agrees",
                            "text"),
    Kind.ROBOT_LATCH: ("estops",),  # and either latches/action/why, or event="own_estop" with serial
    Kind.JOURNAL_REPAIRED: ("bytes_dropped", "text"),
    Kind.SESSION_START: ("port", "resumed", "done", "firmware"),
    Kind.SESSION_END: ("status", "reason"),
    Kind.POSE: ("pose", "set", "label", "d_m", "lengths_m", "tensions_N", "seconds"),
    Kind.LATCH: ("latches", "action"),
    Kind.FIT: ("out", "data_file", "data_sha256"),
}


def new_record(seq: int, kind: Kind | str, fields: dict) -> dict:
    """The record to append as number `seq`; TypeError if `kind` is not a Kind (a program's
    mistake, caught before anything is written)."""
    try:
        kind = Kind(kind)
    except ValueError:
        raise TypeError(f"{kind!r} is not a journal record kind ({', '.join(Kind)})") from None
    return {"seq": seq, "kind": kind.value, **fields}


def check_fields(kind: Kind, fields: dict) -> None:
    """TypeError if a record of `kind` lacks a field of REQUIRED (the executor checks every record
    of a run before it is journalled; the store itself keeps any record of a known kind)."""
    missing = [name for name in REQUIRED[Kind(kind)] if name not in fields]
    if missing:
        raise TypeError(f"a {kind} record needs {', '.join(missing)}")


class BadRecord(Exception):
    """A journal line that is not a record; `why` says how (the caller names the file)."""

    def __init__(self, why: str):
        super().__init__(why)
        self.why = why


def parse_line(raw: bytes) -> dict:
    """One complete journal line as a record; BadRecord if it is not one. Kinds this version does
    not know are kept (a newer tenslab's journal still reads)."""
    try:
        record = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise BadRecord("is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise BadRecord(f"is not valid JSON ({exc.msg})") from None
    if not isinstance(record, dict) or "kind" not in record or "seq" not in record:
        raise BadRecord("is not a journal record (no seq or kind)")
    return record


def of_kind(records: Iterable[dict], *kinds: Kind) -> Iterator[dict]:
    """The records of any of `kinds`, in journal order."""
    return (r for r in records if r.get("kind") in kinds)


def last_of(records: Iterable[dict], kind: Kind) -> dict | None:
    """The last record of `kind` (None: there is none)."""
    found = None
    for record in of_kind(records, kind):
        found = record
    return found


# Link counters that mean trouble (tenslab.drivers.LinkStats): the executor logs a change with the
# step it hit, the manifest keeps the last attempt's, the report shows them.
LINK_TROUBLE = ("retries", "timeouts", "naks", "bad_frames", "garbage_bytes", "stale_replies", "failed",
                "disconnects", "reconnects", "firmware_resets", "heartbeat_failures")
