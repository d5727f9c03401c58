"""`tenslab calibrate --port` as a session folder (issue 10 item 10): progress with time left,
every pose journaled as it is read, Ctrl-C and SIGKILL keep every pose, `--resume` reads the
rest and never clears an emergency stop. Against the simulated robot through real pyserial
(sim://); a short schedule (2 random fit poses, 1 random held-out, 2 readings: 29 poses) and a
fast simulated actuator (speed=1 m/s) keep each session to seconds."""

from __future__ import annotations

import _thread
import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
from click.testing import CliRunner

from tenslab.cli import main
from tenslab.runner.calibration import open_folder, poses_done

SHORT = ["--random", "2", "--holdout-random", "1", "--repeats", "2", "--ramp-speed", "100", "--settle", "0"]
N_POSES = 1 + 24 + 2 + 1 + 1  # neutral, one per edge, random fit, the Table 2 policy, random held out
_names = itertools.count(1)


def sim_url(seed=3):
    return f"sim://six-rod?seed={seed}&speed=1.0&watchdog=30&name=cal-session-{os.getpid()}-{next(_names)}"


def only_folder(directory: Path) -> Path:
    (folder,) = [p for p in directory.iterdir() if p.is_dir()]
    return folder


def journal(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "journal.jsonl").read_text().splitlines()]


def interrupt_after(folder_dir: Path, n_poses: int) -> threading.Thread:
    """Ctrl-C (SIGINT to the main thread) once, as a person presses stop once, when the session's
    journal holds `n_poses` poses (poses are read only inside its signal-handled section);
    `thread.pressed_at`: how many poses the journal held then."""
    def poses():
        return max((p.read_text().count('"kind":"pose"') for p in folder_dir.glob("*/journal.jsonl")), default=0)

    def watch():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not thread.finished.is_set():
            n = poses()
            if n >= n_poses:
                thread.pressed_at = n
                _thread.interrupt_main(signal.SIGINT)
                return
            time.sleep(0.01)
    thread = threading.Thread(target=watch, daemon=True)
    thread.pressed_at, thread.finished = None, threading.Event()  # set `finished` once the session returned
    thread.start()
    return thread


def recorded_lengths(folder: Path) -> dict[int, np.ndarray]:
    """pose -> [readings, edges] lengths of the session's recording.csv."""
    from tenslab.robots import load_robot
    edges = load_robot("six-rod").edge_names()
    frame = pd.read_csv(folder / "recording.csv", comment="#")
    return {int(p): g.pivot(index="reading", columns="edge", values="length_m")[edges].to_numpy()
            for p, g in frame.groupby("pose")}


def test_ctrl_c_keeps_every_pose_and_resume_leaves_the_estop_to_a_person(tmp_path, capsys):
    runner, url, sessions = CliRunner(), sim_url(), tmp_path / "sessions"
    out = tmp_path / "cal.toml"
    args = ["calibrate", "--port", url, "--robot", "six-rod", "--out", str(out), "--dir", str(sessions), *SHORT]
    presses = interrupt_after(sessions, 5)
    # SIGINT ignored, as a background job of a shell without job control inherits it (and as a
    # pytest-xdist worker has it): calibrate still hears Ctrl-C while the robot moves
    ignored = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        first = runner.invoke(main, args)
    finally:
        signal.signal(signal.SIGINT, ignored)
    presses.finished.set()
    presses.join()
    print(first.output)
    assert presses.pressed_at is not None, "the session ended before it could be interrupted"
    assert first.exit_code == 130, first.output
    folder = only_folder(sessions)
    kept = {r["pose"]: r for r in journal(folder) if r["kind"] == "pose"}
    assert len(kept) <= presses.pressed_at + 1  # the one press was honoured within the pose being read
    assert len(kept) >= 5 and sorted(kept) == list(range(len(kept)))  # in order, none lost, none twice
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["status"] == "interrupted" and manifest["poses_done"] == len(kept)
    assert manifest["reason"] == f"Ctrl-C after {len(kept)} of {N_POSES} poses"
    # progress: every pose a line with the time left (not a terminal), then what to do
    lines = [line for line in first.output.splitlines() if line.startswith("pose ")]
    # (Ctrl-C may land between a pose's journal record and its progress line)
    assert len(kept) - 1 <= len(lines) <= len(kept) and lines[0].startswith(f"pose 1/{N_POSES} (neutral, ")
    assert all(" left" in line for line in lines)
    assert "\nthe robot: emergency stop latched\n" in first.output
    assert f"go on with: tenslab estop --port {url} --clear, then tenslab calibrate --resume {folder}" in first.output
    assert [r for r in journal(folder) if r["kind"] == "stopped"][0]["safe_state"] == "emergency stop latched"
    assert not out.exists()

    # the emergency stop Ctrl-C latched is a person's stop: resume refuses, moves nothing, says how
    refused = runner.invoke(main, ["calibrate", "--resume", folder.name, "--dir", str(sessions)])
    print(refused.output)
    assert refused.exit_code == 1 and "ESTOP latched" in refused.output
    assert f"tenslab estop --port {url} --clear" in refused.output
    assert [r["action"] for r in journal(folder) if r["kind"] == "latch"] == ["refused: left for a person to clear"]
    assert len(poses_done(open_folder(folder))) == len(kept)
    probe = runner.invoke(main, ["probe", "--port", url])
    assert "latched: ESTOP" in probe.output, probe.output

    # a person clears it; the resume reads the rest and fits
    assert runner.invoke(main, ["estop", "--port", url, "--clear"]).exit_code == 0
    done = runner.invoke(main, ["calibrate", "--resume", str(folder)])
    print(done.output)
    assert done.exit_code == 0, done.output
    assert f"{len(kept)} already read" in done.output and f"pose {N_POSES}/{N_POSES}" in done.output
    assert out.exists() and (tmp_path / "cal.data.csv").exists()
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["status"] == "completed" and manifest["poses_done"] == N_POSES
    assert [a["status"] for a in manifest["attempts"]] == ["interrupted", "failed", "completed"]
    lengths = recorded_lengths(folder)
    assert sorted(lengths) == list(range(N_POSES))
    for pose, record in kept.items():  # the first attempt's readings, bit for bit
        assert np.array_equal(lengths[pose], np.array(record["lengths_m"]))
    with capsys.disabled():
        print(f"\ncalibration session: Ctrl-C after {len(kept)} poses kept all {len(kept)}; "
              f"resumed to {N_POSES} after a person's estop --clear")

    again = runner.invoke(main, ["calibrate", "--resume", str(folder)])
    assert again.exit_code == 1 and "already completed" in again.output and "not touched" in again.output


def test_sigkill_keeps_every_pose_and_resume_checks_the_robot(tmp_path, capsys):
    url, sessions, out = sim_url(), tmp_path / "sessions", tmp_path / "cal.toml"
    env = {**os.environ, "TENSLAB_TRACE": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "tenslab.cli", "calibrate", "--port", url, "--robot", "six-rod",
                             "--out", str(out), "--dir", str(sessions), *SHORT],
                            stderr=subprocess.PIPE, text=True, env=env)
    durable = 0
    for line in proc.stderr:  # a pose's trace is printed after its record is fsync'd
        durable += "kind=pose" in line
        if durable == 6:
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    folder = only_folder(sessions)
    session = open_folder(folder)  # its lock is free: a dead process, marked interrupted
    assert session.status == "interrupted" and "killed or crashed" in session.manifest["reason"]
    kept = poses_done(session)
    assert len(kept) >= 6 and sorted(kept) == list(range(len(kept)))

    runner = CliRunner()
    other = runner.invoke(main, ["calibrate", "--resume", str(folder), "--port", sim_url(seed=4)])
    assert other.exit_code == 1 and "was started on robot SIM-six-rod-0003" in other.output, other.output
    assert len(poses_done(open_folder(folder))) == len(kept)

    done = runner.invoke(main, ["calibrate", "--resume", str(folder)])  # a fresh simulated robot, same seed
    print(done.output)
    assert done.exit_code == 0, done.output
    lengths = recorded_lengths(folder)
    assert sorted(lengths) == list(range(N_POSES))
    for pose, record in kept.items():
        assert np.array_equal(lengths[pose], np.array(record["lengths_m"]))
    records = journal(folder)
    assert [r["kind"] for r in records].count("pose") == N_POSES  # none read twice
    with capsys.disabled():
        print(f"\ncalibration session: SIGKILL after {durable} durable poses kept {len(kept)}; resumed to {N_POSES}")


def test_resume_of_what_is_not_a_session_is_one_line(tmp_path):
    result = CliRunner().invoke(main, ["calibrate", "--resume", "nope", "--dir", str(tmp_path)])
    assert result.exit_code == 1
    assert result.output == f"Error: nope: not a calibration session (no manifest.json; sessions are in {tmp_path})\n"
