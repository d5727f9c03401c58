"""The robot in the loop, end to end (issue 19, item 5): `tenslab firmware serve` (the native C
firmware behind its pty, on tenslab's plant) in one process, and tenslab's own commands against
its port in others, as a lab would type them: `tenslab run` (Table 3 on the relax twin, within
the paper's 5.25 % max error; forward-roll on the MuJoCo plant), `tenslab estop --port` stopping
a run, `tenslab calibrate --port`. Skipped where the firmware cannot be built (no gcc or make).

Each test serves its own firmware (its own state folder): the speed and the plant differ, and
a latch left by one test must never be found by another."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import note
from runner_helpers import experiment_text, until_samples, write_experiment
from test_calibration_sim import true_rest_at

from tenslab import portowner as owner
from tenslab import sim
from tenslab.calibration.files import load_calibration
from tenslab.cli import main
from tenslab.drivers import FirmwareError, Link
from tenslab.robots import load_robot

pytest.importorskip("tenslab.firmware.build", reason="the native build (tenslab.firmware.build) is branch fw-core's")
pytestmark = pytest.mark.skipif(not (shutil.which("gcc") and shutil.which("make")), reason="needs gcc and make")

# One firmware header for every test (one build, cached): the shipped table3's simulated robot
# (seed 1, 0.1 m/s), with a 5 s watchdog (a loaded 2-core machine has paused a host past 1 s).
SERVE = ("--seed", "1", "--speed", "0.1", "--watchdog", "5")
PAPER_MAX_ERROR = 5.25  # %, the paper's Table 3
NATIVE = "tenslab-c/0.1.0+linux"  # HELLO fw= of the native build (firmware/src/linux/board.h)


def _tenslab(*args):
    return [sys.executable, "-m", "tenslab.cli", *map(str, args)]


def serving(tmp_path):
    """start(*options) -> (its port, its stderr so far as a function): `tenslab firmware serve` as
    a child process (its own state folder), ended by Ctrl-C (SIGINT) when the generator ends."""
    children = []
    env = {**os.environ, "TENSLAB_STATE_DIR": str(tmp_path / "state")}

    def start(*options):
        log = open(tmp_path / f"serve-{len(children)}.err", "w+")
        child = subprocess.Popen(_tenslab("firmware", "serve", "--robot", "six-rod", *options), env=env,
                                 stdout=subprocess.PIPE, stderr=log, text=True)
        children.append((child, log))
        first = child.stdout.readline().strip()  # (a first build of this header takes a while: make)
        log.seek(0)
        assert first.startswith("port: /dev/pts/"), (first, log.read())

        def said():
            log.seek(0)
            return log.read()

        return first.removeprefix("port: "), said

    yield start
    for child, log in children:
        if child.poll() is None:
            child.send_signal(signal.SIGINT)
            try:
                assert child.wait(15) == 0, "firmware serve did not end cleanly on Ctrl-C"
            finally:
                if child.poll() is None:
                    child.kill()
        log.seek(0)
        said = log.read()
        assert "plant link closed" not in said and "malformed" not in said, said
        log.close()


@pytest.fixture
def serve(tmp_path):
    """serve(*options) -> its port (serving)."""
    for start in serving(tmp_path):
        yield lambda *options: start(*options)[0]


def _run(port, runs, *args, timeout=300):
    return subprocess.run(_tenslab("run", *args, "--port", port, "--runs-dir", runs, "-q"), capture_output=True,
                          text=True, timeout=timeout)


def _folder(runs):
    (folder,) = runs.iterdir()
    manifest = json.loads((folder / "manifest.json").read_text())
    return folder, manifest


def rolled_forward(report: str) -> tuple[int, float]:
    """(rolls, cm travelled by the host's estimate) of a forward-roll run's report, which starts
    on (2,7,9) and counts one stance more than its rolls."""
    rolled = re.search(r"Stances in turn \(nodes on the floor, from the robot's ground contacts\): (.*?); "
                       r"(\d+) rolls\.\s+Distance travelled: \*\*([0-9.]+) cm, an estimate\*\*", report)
    assert rolled, report[-1500:]
    stances, rolls, cm = rolled.group(1).split(" -> "), int(rolled.group(2)), float(rolled.group(3))
    assert stances[0] == "(2,7,9)" and len(stances) == rolls + 1
    return rolls, cm


def _summary_max(report: str) -> float:
    """The report's max error % over every deformation measured (its Summary line)."""
    match = re.search(r"## Summary\s+Error % over every deformation measured: max ([0-9.]+),", report)
    assert match, report[-800:]
    return float(match.group(1))


def test_table3_on_the_native_firmware_is_within_the_papers_max_error(serve, tmp_path):
    port = serve(*SERVE)
    start = time.monotonic()
    done = _run(port, tmp_path / "runs")
    seconds = time.monotonic() - start
    assert done.returncode == 0, done.stderr[-2000:]
    folder, manifest = _folder(tmp_path / "runs")
    assert manifest["status"] == "completed"
    assert manifest["firmware"]["firmware"] == NATIVE  # it ran on the C firmware, not a simulator
    report = (folder / "report.md").read_text()
    worst = _summary_max(report)
    errors = [float(row.split("|")[5]) for row in report.splitlines()
              if re.match(r"\| \d+-\d+ \|", row)]  # each edge's error % in the Table 3 rows
    assert len(errors) == 24 and max(errors) == pytest.approx(worst, abs=0.006)
    note(f"tenslab run table3 --port {port} on the native firmware (relax plant, seed 1): "
         f"{seconds:.1f} s, max error {worst:.2f} % (paper: {PAPER_MAX_ERROR} %)")
    assert worst < PAPER_MAX_ERROR


def test_forward_roll_on_the_mujoco_plant_through_the_native_firmware(serve, tmp_path):
    # set down on the first policy's base, as the runner does for sim:// (2,7,9: forward-roll.toml's first CO)
    port = serve(*SERVE, "--physics", "mujoco", "--base", "2,7,9")
    start = time.monotonic()
    done = _run(port, tmp_path / "runs", "forward-roll")
    seconds = time.monotonic() - start
    assert done.returncode == 0, done.stderr[-2000:]
    folder, manifest = _folder(tmp_path / "runs")
    assert manifest["status"] == "completed" and manifest["firmware"]["firmware"] == NATIVE
    report = (folder / "report.md").read_text()
    rolls, cm = rolled_forward(report)
    note(f"tenslab run forward-roll on the native firmware (MuJoCo plant, seed 1): {seconds:.1f} s, "
         f"{rolls} rolls, {cm:.1f} cm, max error {_summary_max(report):.2f} %")
    assert rolls >= 3 and cm > 50  # three COC steps: it rolled forward over the floor, stance by stance



def estop_during_a_run(port, tmp_path):
    """`tenslab estop --port` while a `tenslab run` holds the port: the stop goes through the run's
    process, which fails with ESTOP. Then the firmware itself, read over a link of its own:
    (seconds the estop took, STAT's latches, POS, POS 0.3 s later, the refusal of a SET)."""
    exp = write_experiment(tmp_path, experiment_text(port, 'policy = "table2-mgmc-co"\nrepeat = 20'))
    runs = tmp_path / "runs"
    child = subprocess.Popen(_tenslab("run", exp, "--runs-dir", runs, "-q"), stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True, env={**os.environ, "TENSLAB_TRACE": "1"})
    try:
        until_samples(child, 4)  # the run is under way, reading the robot
        assert owner.find_owner(port)["pid"] == child.pid  # the run holds the port: the stop goes through it
        started = time.monotonic()
        result = CliRunner().invoke(main, ["estop", "--port", port])
        answered = time.monotonic() - started
        assert result.exit_code == 0, result.output
        assert "emergency stop latched" in result.output and f"sent by process {child.pid}" in result.output
        assert child.wait(timeout=60) != 0
        child.stderr.read()
    finally:
        if child.poll() is None:
            child.kill()
    _, manifest = _folder(runs)
    assert manifest["status"] == "failed" and "ESTOP" in manifest["reason"]
    with Link.open(port, heartbeat=False) as link:
        latched = link.request("STAT").fields["latch"].split(",")
        first = np.array(link.request("POS").values, float)
        time.sleep(0.3)
        later = np.array(link.request("POS").values, float)
        with pytest.raises(FirmwareError) as refused:
            link.request("SET", 0, 250000)
    return answered, latched, first, later, refused.value


def test_estop_stops_a_run_on_the_native_firmware(serve, tmp_path):
    answered, latched, first, later, refused = estop_during_a_run(serve(*SERVE), tmp_path)
    assert "ESTOP" in latched  # the firmware itself holds the latch, and nothing moves
    assert np.array_equal(first, later)
    assert (refused.code, refused.name) == (6, "ESTOP")
    note(f"tenslab estop --port on the native firmware: returned after {answered * 1000:.0f} ms")


def calibrate_short(port, tmp_path, firmware, seed=1, why=lambda: ""):
    """`tenslab calibrate --port` on a short schedule (3 random poses, 2 held out, 4 readings a pose)
    against a plant of `seed`: (seconds, its fit section, each rest length's error in mm against
    the plant's hidden truth). The calibration names `firmware` and the simulated serial."""
    out = tmp_path / "cal.toml"
    start = time.monotonic()
    result = CliRunner().invoke(main, ["calibrate", "--port", port, "--robot", "six-rod", "--out", str(out),
                                       "--random", "3", "--holdout-random", "2", "--repeats", "4",
                                       "--ramp-speed", "100", "--settle", "0.1", "--dir", str(tmp_path / "sessions")])
    seconds = time.monotonic() - start
    assert result.exit_code == 0, (result.output[-2000:], why())
    cal = load_calibration(out)
    assert cal.header["firmware_version"] == firmware and cal.header["firmware_serial"] == f"SIM-six-rod-{seed:04d}"
    robot = load_robot("six-rod")  # the plant's truth: the same seed's hidden springs and actuator calibration
    hidden = sim.hidden_parameters(robot, seed)
    channels = sim.channel_table(robot, sim.SimConfig(seed=seed))
    entries = [cal.doc["edges"][n] for n in robot.edge_names()]
    d_ref = np.array([e["d_ref_m"] for e in entries])
    err = (np.array([e["rest_m"] for e in entries]) - true_rest_at(robot, hidden, channels, d_ref)) * 1e3
    return seconds, cal.doc["fit"], err


def test_calibrate_against_the_native_firmware(serve, tmp_path):
    # (at 0.1 m/s the core's dead band, speed/400, is 0.25 mm: a channel settles that close to its target)
    seconds, fit, err = calibrate_short(serve(*SERVE), tmp_path, NATIVE)
    note(f"tenslab calibrate --port on the native firmware (relax plant, seed 1, short schedule): "
         f"{seconds:.1f} s, rest error max {np.abs(err).max():.2f} mm; held-out rms "
         f"{fit['rms_holdout_nominal_m'] * 1e3:.2f} -> {fit['rms_holdout_calibrated_m'] * 1e3:.2f} mm")
    assert fit["rms_holdout_calibrated_m"] < fit["rms_holdout_nominal_m"] / 1.5
    assert np.abs(err).max() < 3.0
