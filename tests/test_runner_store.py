"""Run folders: durable journal, torn lines, atomic manifest, dead runs marked interrupted, samples table."""

import json
import os

import numpy as np
import pytest

from tenslab.runner.store import (
    INTERRUPTED,
    JOURNAL,
    MANIFEST,
    RUNNING,
    RunFolder,
    RunFolderError,
    list_runs,
    samples_frame,
)

EDGES = ["1-5", "1-6", "2-7"]


def _run(tmp_path):
    return RunFolder.create(tmp_path, "t", {"experiment": {"name": "t"}, "edges": EDGES, "status": RUNNING},
                            "[experiment]\n")


def test_journal_records_are_on_disk_when_append_returns(tmp_path, monkeypatch):
    run = _run(tmp_path)
    run.open_journal()
    synced, fsync = [], os.fsync

    def recording_fsync(fd):  # the real fsync, noting which file and how long it was then
        synced.append((os.fstat(fd).st_ino, os.fstat(fd).st_size))
        fsync(fd)
    monkeypatch.setattr(os, "fsync", recording_fsync)
    rec = run.append("sample", unit="1.1.1", measured_m=np.array([0.4, np.nan, 0.3]), settled=np.bool_(True))
    monkeypatch.undo()
    journal = os.stat(run.path / JOURNAL)
    # made durable before append returned: the journal itself was fsync'd, with the whole record in it
    assert (journal.st_ino, journal.st_size) in synced
    # read through another file handle, as another process would
    with open(run.path / JOURNAL) as f:
        lines = f.readlines()
    assert json.loads(lines[-1]) == rec
    assert rec["measured_m"] == [0.4, None, 0.3] and rec["settled"] is True
    run.release()


def test_a_torn_last_line_is_skipped_then_cut_when_the_journal_reopens(tmp_path):
    run = _run(tmp_path)
    run.open_journal()
    for n in range(3):
        run.append("event", n=n)
    run.release()
    with open(run.path / JOURNAL, "a") as f:
        f.write('{"seq":4,"kind":"sam')  # a crash mid-write
    assert [r["seq"] for r in run.records()] == [1, 2, 3]
    run.acquire()
    run.open_journal()
    rec = run.append("event", n=99)
    assert rec["seq"] == 5  # 4 is the repair note
    records = run.records()
    assert [r["seq"] for r in records] == [1, 2, 3, 4, 5]
    assert records[3]["kind"] == "journal_repaired" and records[3]["bytes_dropped"] == len('{"seq":4,"kind":"sam')
    run.release()


def test_a_running_run_whose_process_is_gone_is_marked_interrupted(tmp_path):
    run = _run(tmp_path)
    run.open_journal()
    run.write_manifest(position={"unit": "1.1.1", "stage": "deformation"})
    run.start_attempt()
    run.append("sample", unit="1.1.1")
    # still held: opening it from elsewhere leaves it running
    assert RunFolder.open(run.path).status == RUNNING
    run._journal.close()
    os.close(run._lock_fd)  # the process dies: the kernel drops its lock, nobody updates the manifest
    run._lock_fd = run._journal = None
    again = RunFolder.open(run.path)
    assert again.status == INTERRUPTED
    on_disk = json.loads((run.path / MANIFEST).read_text())
    assert on_disk["status"] == INTERRUPTED and on_disk["position"]["stage"] == "deformation"
    assert on_disk["last_seq"] == 1 and on_disk["attempts"][-1]["status"] == INTERRUPTED
    assert [r.path for r in list_runs(tmp_path)] == [run.path]


def test_a_run_being_written_cannot_be_taken_by_another_writer(tmp_path):
    run = _run(tmp_path)
    other = RunFolder.open(run.path)
    with pytest.raises(RunFolderError, match="being written by another process"):
        other.acquire()
    run.release()
    other.acquire()
    other.release()


def test_open_names_what_is_wrong(tmp_path):
    with pytest.raises(RunFolderError, match="not a run folder"):
        RunFolder.open(tmp_path / "nope")
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / MANIFEST).write_text("{")
    with pytest.raises(RunFolderError, match="not valid JSON"):
        RunFolder.open(tmp_path / "x")


def test_samples_frame_has_one_row_per_edge_per_sample():
    records = [{"kind": "sample", "seq": s, "attempt": 1, "t": 1.0 + s, "elapsed_s": s, "unit": "1.1.1", "step": 1,
                "repeat": 1, "sub": 1, "part": 1, "stage": "deformation", "phase": "settle", "poll": s,
                "policy": "p", "source": "firmware", "settled": None, "commanded_m": [0.2, 0.3, 0.25],
                "actuator_m": None, "predicted_m": [0.4, 0.41, 0.42], "measured_m": [0.41, None, 0.43],
                "error_percent": [2.5, None, 2.4], "tension_N": None, "predicted_tension_N": [1, 2, 3]}
               for s in (1, 2)] + [{"kind": "event", "seq": 3}]
    frame = samples_frame(records, EDGES)
    assert len(frame) == 6
    assert list(frame["edge"]) == EDGES * 2 and list(frame["seq"]) == [1, 1, 1, 2, 2, 2]
    assert frame["measured_m"].isna().tolist() == [False, True, False] * 2
    assert frame["actuator_m"].isna().all()
    assert frame.loc[2, "predicted_m"] == 0.42
