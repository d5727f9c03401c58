"""Runs on the simulated robot, through the whole serial stack (real pyserial, no mock of the link).

End to end (files, predicted = solver, measured = firmware, error % as the paper's), the main
job on the command line, a SIGKILL part-way and --resume, Ctrl-C (SIGINT) and the robot's
safe state, injected link faults, a cable pulled for good, a firmware reset.
"""

import io
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from runner_helpers import experiment_text, recording_entities, recording_scalars, sim_url, write_experiment
from runner_helpers import report_rows as _report_rows

import tenslab.sim as sim_mod
from tenslab.cli import main
from tenslab.experiments.loader import load_experiment
from tenslab.policies import load_policy
from tenslab.relax import relax
from tenslab.runner import session
from tenslab.runner.progress import Progress
from tenslab.runner.robot import DriverRobot
from tenslab.runner.store import RunFolder

ROOT = Path(__file__).resolve().parents[1]
RUN_FILES = ("manifest.json", "journal.jsonl", "samples.parquet", "report.md", "recording.rrd", "experiment.toml")


class SpyRobot(DriverRobot):
    """The real driver; keeps every reading it hands to the executor, to compare with the journal."""

    def __init__(self, driver):
        super().__init__(driver)
        self.readings = []

    def read(self):
        reading = super().read()
        self.readings.append(reading)
        return reading

    def poll(self):  # a settle poll (LEN and STAT): a reading too
        reading = super().poll()
        self.readings.append(reading)
        return reading


def _spy_factory(spies):
    def factory(url, robot):
        from tenslab.drivers import connect
        spies.append(SpyRobot(connect(url, robot)))
        return spies[-1]
    return factory


class Trigger:
    """A sink that calls `action` once, at the first record `when(record)` accepts."""

    def __init__(self, when, action):
        self.when, self.action, self.fired = when, action, False

    def handle(self, r):
        if not self.fired and self.when(r):
            self.fired = True
            self.action()


def _first_settle_sample(stage):
    return lambda r: r["kind"] == "sample" and r["stage"] == stage and r["phase"] == "settle"


def test_table3_end_to_end(tmp_path):
    exp = load_experiment(write_experiment(tmp_path, experiment_text(sim_url())))
    spies, shown = [], io.StringIO()
    out = session.start(exp, runs_dir=tmp_path / "runs", robot_factory=_spy_factory(spies),
                        progress=Progress(len(exp.units), stream=shown, live=False))
    assert out.status == "completed", out.reason
    lines = shown.getvalue().splitlines()
    stages = [ln.split("] ", 1)[1].strip() for ln in lines if "] " in ln]
    # what it is doing before the first step, said at once (issue 22 item 8), then the step
    assert "opening the recording" in stages[0] and stages[1].startswith("connecting to the robot on sim://")
    assert stages[2].startswith("predicting the first step") and stages[3].startswith("step 1/1 [1.1.1]")
    assert [s for s in stages if s in ("rest", "deformation (table2-mgmc-co)", "recovery")] == [
        "rest", "deformation (table2-mgmc-co)", "recovery"]
    assert sum(s.startswith("settled in") for s in stages) == 3 and stages[-1] == "run completed"
    folder = out.run.path
    for name in RUN_FILES:
        assert (folder / name).stat().st_size > 0, name
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["status"] == "completed" and manifest["units_done"] == 1
    assert manifest["firmware"]["serial"].startswith("SIM-six-rod")

    records = out.run.records()
    samples = [r for r in records if r["kind"] == "sample"]
    # every sample is exactly what the driver read from the firmware, in order (poll k = k-th reading)
    readings = spies[0].readings
    assert [s["poll"] for s in samples] == list(range(1, len(readings) + 1))
    for s in samples:
        np.testing.assert_array_equal(s["measured_m"], readings[s["poll"] - 1].lengths)

    policy = load_policy("table2-mgmc-co")
    predicted = relax(exp.robot, policy.d, policy.start_positions)[0].lengths
    (measure,) = [s for s in samples if s["stage"] == "deformation" and s["phase"] == "measure"]
    measured = np.array(measure["measured_m"])
    np.testing.assert_allclose(measure["predicted_m"], predicted, rtol=0, atol=1e-12)
    errors = np.abs(measured - predicted) / predicted * 100
    rows = _report_rows(out.report)
    for e, name in enumerate(exp.robot.edge_names()):
        d_cm, pred_cm, meas_cm, err = rows[name][:4]
        assert pred_cm == pytest.approx(round(predicted[e] * 100, 2), abs=1e-9)
        assert meas_cm == pytest.approx(round(measured[e] * 100, 2), abs=1e-9)
        assert err == pytest.approx(round(errors[e], 2), abs=1e-9)
    assert f"max {errors.max():.2f}, mean {errors.mean():.2f}, rms {np.sqrt(np.mean(errors ** 2)):.2f}" in out.report
    assert errors.max() < 5.0  # the sim's hidden springs deviate by <= 5 %: errors of the paper's size

    frame = pd.read_parquet(folder / "samples.parquet")
    assert len(frame) == len(samples) * exp.robot.n_edges
    rows_pq = frame[(frame.stage == "deformation") & (frame.phase == "measure")].sort_values("edge_index")
    np.testing.assert_array_equal(rows_pq.measured_m.to_numpy(), measured)
    np.testing.assert_allclose(rows_pq.error_percent.to_numpy(), errors, rtol=1e-12)

    # the recording, read back with rerun's own reader: one series per edge, every sample in it
    scalars = recording_scalars(folder / "recording.rrd")
    for e, name in enumerate(exp.robot.edge_names()):
        for series in (f"/lengths/{name}/measured", f"/lengths/{name}/predicted", f"/error/{name}"):
            assert len(scalars[series]) == len(samples), series
        values = scalars[f"/lengths/{name}/measured"]
        np.testing.assert_allclose(values[:, 1], [s["measured_m"][e] * 100 for s in samples], rtol=1e-6)
        np.testing.assert_array_equal(values[:, 0], [s["seq"] for s in samples])
    entities = recording_entities(folder / "recording.rrd")
    assert {"/robot/predicted/cables", "/robot/predicted/rods", "/robot/measured/cables", "/report"} <= set(entities)
    assert not any(p.startswith("/robot/ground") or p.startswith("/heuristic") for p in entities)  # form-finding


def test_the_main_job_and_the_run_commands(tmp_path):
    """`tenslab run` with no argument: the shipped Table 3 on the simulated six-rod; then runs, report."""
    url = load_experiment("table3").port
    sim_mod.discard(url)  # a freshly powered robot
    runs = str(tmp_path / "runs")
    result = CliRunner().invoke(main, ["run", "--runs-dir", runs, "-q"])
    assert result.exit_code == 0, result.output
    rows = _report_rows(result.output)
    assert len(rows) == 24
    assert "measured cm (firmware, simulated robot)" in result.output and "max " in result.output
    (folder,) = Path(runs).iterdir()
    listed = CliRunner().invoke(main, ["runs", "--runs-dir", runs])
    assert re.search(rf"{folder.name}\s+completed\s+1/1", listed.output)
    again = CliRunner().invoke(main, ["report", folder.name, "--runs-dir", runs])
    assert again.exit_code == 0 and again.output == (folder / "report.md").read_text()
    done = CliRunner().invoke(main, ["run", "--resume", folder.name, "--runs-dir", runs])
    assert done.exit_code != 0 and "already completed" in done.output
    sim_mod.discard(url)


def test_the_readme_starts_with_the_main_job():
    lines = [ln.strip() for ln in (ROOT / "README.md").read_text().splitlines() if ln.startswith("    python3 -m venv")]
    assert lines[0].endswith("&& .venv/bin/tenslab run")
    assert lines[1].endswith("python -m pytest -q -n auto")  # one pytest-xdist worker per core


def _serve(speed=0.2):
    from tenslab.robots import load_robot
    from tenslab.sim import SimConfig, SimRobot
    from tenslab.sim.server import SimServer
    sim = SimRobot(load_robot("six-rod"), SimConfig(seed=3, speed=speed, watchdog=10))  # no trip under load
    return sim, SimServer(sim).start()


def _child(exp_path, runs, sigint_ignored=False):
    """`tenslab run` in a child; `sigint_ignored`: started as a shell without job control starts
    a background job, with SIGINT ignored (inherited through exec)."""
    env = {**os.environ, "TENSLAB_TRACE": "1"}
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None
    return subprocess.Popen([sys.executable, "-m", "tenslab.cli", "run", str(exp_path), "--runs-dir", str(runs), "-q"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env, preexec_fn=ignore)


def _ctrl_c(child, journal: Path) -> int:
    """SIGINT the child once, as a person presses stop once, and read its stderr to the end.
    The journal's last seq on disk when it was pressed (the trace lines in the pipe lag behind
    the child: counting them after the press counts samples taken before it)."""
    records = journal.read_text().splitlines()
    child.send_signal(signal.SIGINT)
    child.stderr.read()
    return json.loads(records[-1])["seq"] if records else 0


def _honoured_at_once(folder: Path, pressed_at: int) -> None:
    """The run stopped for the one press: at most the sample being taken then came after it."""
    after = [r for r in RunFolder.open(folder).records() if r["seq"] > pressed_at]
    samples = [r for r in after if r["kind"] == "sample"]
    assert len(samples) <= 1, f"{len(samples)} samples after the press: it was not honoured at once"
    assert any(r["kind"] == "stopped" and "Ctrl-C" in r.get("reason", "") for r in after), after


def _until(child, n_samples):
    """(seq, kind) of every record the child made durable, up to its n-th sample."""
    acknowledged = []
    for line in child.stderr:
        m = re.match(r"tenslab-trace: journal seq=(\d+) kind=(\w+)", line)
        if m:
            acknowledged.append((int(m[1]), m[2]))
            if sum(k == "sample" for _, k in acknowledged) >= n_samples:
                return acknowledged
    raise AssertionError(f"the child ended early (exit {child.wait()})")


def test_sigkill_part_way_loses_nothing_and_resume_finishes(tmp_path):
    sim, server = _serve()
    try:
        text = experiment_text(server.url, 'policy = "table2-mgmc-co"\nrepeat = 2')
        runs = tmp_path / "runs"
        child = _child(write_experiment(tmp_path, text), runs)
        acknowledged = _until(child, 15)
        child.send_signal(signal.SIGKILL)
        assert child.wait(timeout=30) == -signal.SIGKILL
        (folder,) = runs.iterdir()

        run = RunFolder.open(folder)  # readable; the dead run is marked interrupted where it stopped
        manifest = json.loads((folder / "manifest.json").read_text())
        assert manifest["status"] == "interrupted" and "killed" in manifest["reason"]
        assert manifest["position"]["unit"] in ("1.1.1", "1.2.1") and manifest["position"]["stage"]
        seqs = [r["seq"] for r in run.records()]
        assert seqs == list(range(1, len(seqs) + 1))
        assert {s for s, _ in acknowledged} <= set(seqs)  # nothing acknowledged before the kill is lost
        report = CliRunner().invoke(main, ["report", str(folder)])
        assert "interrupted" in report.output and "stopped at: step" in report.output

        result = CliRunner().invoke(main, ["run", "--resume", str(folder), "-q"])
        assert result.exit_code == 0, result.output
        manifest = json.loads((folder / "manifest.json").read_text())
        assert manifest["status"] == "completed" and manifest["units_done"] == 2
        assert [a["status"] for a in manifest["attempts"]] == ["interrupted", "completed"]
        frame = pd.read_parquet(folder / "samples.parquet")
        before = {s for s, k in acknowledged if k == "sample"}
        assert before <= set(frame.seq)  # the first attempt's samples are in the table too
        assert set(frame.attempt) == {1, 2}
        assert "(not finished)" not in result.output and result.output.count("### Policy table2-mgmc-co") == 2
    finally:
        server.stop()


def test_ctrl_c_puts_the_robot_in_its_safe_state_and_the_run_resumes(tmp_path):
    sim, server = _serve()
    try:
        runs = tmp_path / "runs"
        # three units: after the 10th sample the child has more left than a loaded machine's
        # scheduling lag (with one unit it sometimes finished before the signal reached it)
        text = experiment_text(server.url, 'policy = "table2-mgmc-co"\nrepeat = 3')
        # started with SIGINT ignored, as `tenslab run ... &` from a script is: a stop is still heard
        child = _child(write_experiment(tmp_path, text), runs, sigint_ignored=True)
        _until(child, 10)  # samples are taken only inside the run's signal-handled section
        (folder,) = runs.iterdir()
        pressed_at = _ctrl_c(child, folder / "journal.jsonl")
        assert child.wait(timeout=30) == 130  # one press: no second one to cover a missed first
        _honoured_at_once(folder, pressed_at)
        assert "ESTOP" in sim.firmware.latches  # the firmware's safe state
        manifest = json.loads((folder / "manifest.json").read_text())
        assert manifest["status"] == "interrupted" and "Ctrl-C" in manifest["reason"]
        stopped = [r for r in RunFolder.open(folder).records() if r["kind"] == "stopped"]
        assert "emergency stop" in stopped[0]["safe_state"]

        result = CliRunner().invoke(main, ["run", "--resume", str(folder), "-q"])
        assert result.exit_code == 0, result.output
        assert "ESTOP" not in sim.firmware.latches
        assert json.loads((folder / "manifest.json").read_text())["status"] == "completed"
    finally:
        server.stop()


def _polls_accounted_for(records):
    """Every sensor reading asked for is a sample or a fault: the samples have no silent gap."""
    polls = sorted(r["poll"] for r in records if r["kind"] in ("sample", "fault") and r.get("poll"))
    return polls == list(range(1, len(polls) + 1))


def test_link_faults_are_logged_with_their_step_and_the_run_completes(tmp_path):
    url = sim_url(drop=0.03, corrupt=0.001)
    exp = load_experiment(write_experiment(tmp_path, experiment_text(url)))
    out = session.start(exp, runs_dir=tmp_path / "runs")
    records = out.run.records()
    assert _polls_accounted_for(records)
    link = [r for r in records if r["kind"] == "link"]
    assert out.status == "completed", out.reason  # the faults a session survives: it must complete
    assert link and all(r["unit"] == "1.1.1" and r["stage"] for r in link)
    assert out.run.manifest["link"]["retries"] > 0
    assert "link troubles recovered" in out.report


def test_a_cable_pulled_for_good_stops_the_run_safely_and_it_resumes(tmp_path):
    url = sim_url()
    exp = load_experiment(write_experiment(tmp_path, experiment_text(url, retries=0)))
    sim = sim_mod.attach(url)
    pull = Trigger(_first_settle_sample("deformation"), lambda: sim.unplug(4.0))
    out = session.start(exp, runs_dir=tmp_path / "runs", progress=pull)
    assert out.status == "failed"
    assert "step 1.1.1" in out.reason and "stage deformation" in out.reason and "read (settle) failed" in out.reason
    records = out.run.records()
    (fault,) = [r for r in records if r["kind"] == "fault"]
    assert fault["stage"] == "deformation" and fault["error"] == "LinkDown" and fault["outcome"] == "stop"
    assert _polls_accounted_for(records)
    assert out.run.manifest["position"]["stage"] == "deformation"
    (stopped,) = [r for r in records if r["kind"] == "stopped"]
    # the e-stop went out once the cable was back (the link kept trying for its reconnect time)
    assert "emergency stop latched" in stopped["safe_state"] and "ESTOP" in sim.firmware.latches
    resumed = session.resume(out.run.path)
    assert resumed.status == "completed", resumed.reason


def test_a_firmware_reset_stops_the_run_at_once(tmp_path):
    url = sim_url()
    exp = load_experiment(write_experiment(tmp_path, experiment_text(url)))
    sim = sim_mod.attach(url)
    reset = Trigger(_first_settle_sample("deformation"), sim.reset_firmware)
    out = session.start(exp, runs_dir=tmp_path / "runs", progress=reset)
    assert out.status == "failed" and "RESET" in out.reason and "deformation" in out.reason
    faults = [r for r in out.run.records() if r["kind"] == "fault"]
    assert len(faults) == 1 and faults[0]["outcome"] == "stop"  # a firmware refusal is not retried


def test_an_actuation_the_driver_would_refuse_stops_the_run_before_anything_moves(tmp_path):
    """A robot file allowing 31 cm on a robot whose actuators end at 30 cm: caught before the first command."""
    from tenslab.robots import DATA as ROBOTS
    text = (ROBOTS / "six-rod.toml").read_text()
    assert "max_m = 0.30" in text
    (tmp_path / "long.toml").write_text(text.replace("max_m = 0.30", "max_m = 0.31"))
    (tmp_path / "p.toml").write_text('[policy]\nrobot = "six-rod"\n[actuation.lengths_m]\n"1-5" = 0.305\n')
    url = sim_url()
    exp_text = experiment_text(url, 'policy = "p.toml"').replace('robot = "six-rod"', 'robot = "long.toml"')
    out = session.start(load_experiment(write_experiment(tmp_path, exp_text)), runs_dir=tmp_path / "runs")
    assert out.status == "failed" and "preflight" in out.reason and "edge 1-5" in out.reason
    assert sim_mod.attach(url).firmware.stats.motion_commands == 0  # nothing was commanded
    assert not any(r["kind"] == "sample" for r in out.run.records())


@pytest.mark.parametrize("on_timeout", ["continue", "abort"])
def test_a_settle_timeout_measures_anyway_or_stops(tmp_path, on_timeout):
    """A tolerance below the sensors' noise (1 mm) never settles."""
    text = experiment_text(sim_url(), tol=1e-6, timeout=0.3).replace(
        "poll_s = 0.02", f'poll_s = 0.02\non_timeout = "{on_timeout}"')
    out = session.start(load_experiment(write_experiment(tmp_path, text)), runs_dir=tmp_path / "runs")
    settled = [r for r in out.run.records() if r["kind"] == "settled"]
    assert settled and not any(r["settled"] for r in settled)
    if on_timeout == "continue":
        assert out.status == "completed" and len(settled) == 3
        assert "**Not settled** when measured: not settled within 0.3 s" in out.report
        measures = [r for r in out.run.records() if r["kind"] == "sample" and r["phase"] == "measure"]
        assert [m["settled"] for m in measures] == [False] * 3
    else:
        assert out.status == "failed" and "did not settle within 0.3 s" in out.reason and len(settled) == 1
        assert out.run.manifest["position"]["stage"] == "rest"


@pytest.mark.parametrize("imu", [1, 0])
def test_samples_carry_the_imu_reading_when_the_firmware_has_one(tmp_path, imu):
    """samples.parquet's IMU columns (docs/run-folder.md), read over real pyserial: a firmware with an
    IMU (the relax twin at rest: its static reading) gives a unit quaternion and a specific force
    that, turned into the world frame by that quaternion, is g straight up; without one: NaN."""
    from scipy.spatial.transform import Rotation
    exp = load_experiment(write_experiment(tmp_path, experiment_text(sim_url(imu=imu))))
    out = session.start(exp, runs_dir=tmp_path / "runs")
    assert out.status == "completed", out.reason
    frame = pd.read_parquet(out.run.path / "samples.parquet")
    quaternion = frame[["imu_qw", "imu_qx", "imu_qy", "imu_qz"]].to_numpy()
    force = frame[["imu_fx_m_per_s2", "imu_fy_m_per_s2", "imu_fz_m_per_s2"]].to_numpy()
    if not imu:
        assert np.isnan(quaternion).all() and np.isnan(force).all()
        return
    # a settle poll reads LEN and STAT only (docs/protocol.md, "Wire time at 115200 baud"); the
    # measurement reads everything, the IMU included
    measured = (frame.phase == "measure").to_numpy()
    assert measured.any() and np.isnan(quaternion[~measured]).all()
    quaternion, force = quaternion[measured], force[measured]
    assert np.isfinite(quaternion).all() and np.isfinite(force).all()
    np.testing.assert_allclose(np.linalg.norm(quaternion, axis=1), 1.0, atol=5e-6)  # millionths on the wire
    world = Rotation.from_quat(np.array(quaternion[:, [1, 2, 3, 0]])).apply(np.array(force))  # scipy: scalar last
    np.testing.assert_allclose(world, np.tile([0.0, 0.0, 9.81], (len(world), 1)), atol=0.01)
    # one reading per sample: every edge's row of a sample carries the journal's values
    samples = [r for r in out.run.records() if r["kind"] == "sample" and r["phase"] == "measure"]
    first = frame[frame.seq == samples[0]["seq"]]
    assert len(first) == exp.robot.n_edges
    np.testing.assert_array_equal(first[["imu_qw", "imu_qx", "imu_qy", "imu_qz"]].to_numpy(),
                                  np.tile(samples[0]["imu_quaternion"], (exp.robot.n_edges, 1)))
