"""The ATmega2560 image in the loop, end to end (issue 20, item 3): `tenslab firmware serve
--target avr` (the image in simavr at 115200 baud of wire time, on tenslab's plant) in one
process, and tenslab's own commands against its port in others, as a lab would type them:
`tenslab run forward-roll` on the MuJoCo plant, `tenslab estop --port` stopping a run, `tenslab
calibrate --port`. (Table 3
and the conformance suite against the image: tests/test_firmware_avr.py.) Skipped, naming the
Debian packages, where avr-gcc, avr-libc or simavr are missing.

The harness warns on stderr when the machine is so busy that simavr fell behind real time
(`... ms behind real time`): a run that failed while it warned is run once more, saying so."""

import os
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import note
from runner_helpers import experiment_text, until_samples, write_experiment
from test_calibration_sim import true_rest_at
from test_firmware_native_e2e import _folder, _run, _summary_max, _tenslab

from tenslab import portowner as owner
from tenslab import sim
from tenslab.calibration.files import load_calibration
from tenslab.cli import main
from tenslab.drivers import FirmwareError, Link
from tenslab.firmware import build as fwbuild
from tenslab.robots import load_robot

MISSING = fwbuild.avr_missing()
pytestmark = pytest.mark.skipif(MISSING is not None, reason=f"ATmega2560 image not testable here: {MISSING}")

# the shipped runs' simulated robot (seed 1, 0.1 m/s) with the lab's default 1 s watchdog
SERVE = ("--target", "avr", "--seed", "1", "--speed", "0.1")
AVR = "tenslab-c/0.1.0+avr"  # HELLO fw= of the ATmega2560 image (firmware/src/avr/board.h)
BEHIND = re.compile(r"(\d+) ms behind real time")


@pytest.fixture
def serve(tmp_path):
    """serve(*options) -> (its port, its stderr so far as a function): `tenslab firmware serve` as a
    child process, ended by Ctrl-C (SIGINT)."""
    children = []
    env = {**os.environ, "TENSLAB_STATE_DIR": str(tmp_path / f"state-{len(os.listdir(tmp_path))}")}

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


def _worst_lag_ms(said: str) -> int:
    return max((int(m) for m in BEHIND.findall(said)), default=0)


def _lag_said(lag: int) -> str:
    return f"simavr warned it fell {lag} ms behind real time" if lag else "no lag warning from simavr"


def test_forward_roll_on_the_mujoco_plant_through_the_avr_image(serve, tmp_path):
    for attempt in (1, 2):
        # set down on the first policy's base, as the runner does for sim:// (2,7,9: forward-roll.toml's first CO)
        port, said = serve(*SERVE, "--physics", "mujoco", "--base", "2,7,9")
        runs = tmp_path / f"runs-{attempt}"
        start = time.monotonic()
        done = _run(port, runs, "forward-roll")
        seconds = time.monotonic() - start
        lag = _worst_lag_ms(said())
        if done.returncode == 0 or attempt == 2 or not lag:
            break
        note(f"forward-roll on the AVR image failed while simavr fell {lag} ms behind real time; once more")
    assert done.returncode == 0, (done.stderr[-2000:], _lag_said(lag))
    folder, manifest = _folder(runs)
    assert manifest["status"] == "completed" and manifest["firmware"]["firmware"] == AVR
    report = (folder / "report.md").read_text()
    rolled = re.search(r"Stances in turn \(nodes on the floor, from the robot's ground contacts\): (.*?); "
                       r"(\d+) rolls\.\s+Distance travelled: \*\*([0-9.]+) cm, an estimate\*\*", report)
    assert rolled, report[-1500:]
    stances, rolls, cm = rolled.group(1).split(" -> "), int(rolled.group(2)), float(rolled.group(3))
    assert stances[0] == "(2,7,9)" and len(stances) == rolls + 1
    note(f"tenslab run forward-roll on the AVR image (MuJoCo plant, seed 1): {seconds:.1f} s, {rolls} rolls, "
         f"{cm:.1f} cm, max error {_summary_max(report):.2f} % ({_lag_said(lag)})")
    assert rolls >= 3 and cm > 50  # three COC steps: it rolled forward over the floor, stance by stance


def test_estop_stops_a_run_on_the_avr_image(serve, tmp_path):
    port, said = serve(*SERVE)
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
    with Link.open(port, heartbeat=False) as link:  # the image itself holds the latch, and nothing moves
        latched = link.request("STAT").fields["latch"].split(",")
        first = np.array(link.request("POS").values, float)
        time.sleep(0.3)
        later = np.array(link.request("POS").values, float)
        with pytest.raises(FirmwareError) as refused:
            link.request("SET", 0, 250000)
    assert "ESTOP" in latched
    assert np.abs(first - later).max() <= 110  # still: at most one step of its 10-bit potentiometer (~107 um)
    assert (refused.value.code, refused.value.name) == (6, "ESTOP")
    note(f"tenslab estop --port on the AVR image: returned after {answered * 1000:.0f} ms "
         f"({_lag_said(_worst_lag_ms(said()))})")


def test_calibrate_against_the_avr_image(serve, tmp_path):
    # the short schedule of the native build's test (3 random poses, 2 held out, 4 readings a pose)
    seed = 1
    port, said = serve(*SERVE)
    out = tmp_path / "cal.toml"
    start = time.monotonic()
    result = CliRunner().invoke(main, ["calibrate", "--port", port, "--robot", "six-rod", "--out", str(out),
                                       "--random", "3", "--holdout-random", "2", "--repeats", "4",
                                       "--ramp-speed", "100", "--settle", "0.1", "--dir", str(tmp_path / "sessions")])
    seconds = time.monotonic() - start
    assert result.exit_code == 0, (result.output[-2000:], _lag_said(_worst_lag_ms(said())))
    cal = load_calibration(out)
    assert cal.header["firmware_version"] == AVR and cal.header["firmware_serial"] == f"SIM-six-rod-{seed:04d}"
    robot = load_robot("six-rod")  # the plant's truth: the same seed's hidden springs and actuator calibration
    hidden = sim.hidden_parameters(robot, seed)
    channels = sim.channel_table(robot, sim.SimConfig(seed=seed))
    entries = [cal.doc["edges"][n] for n in robot.edge_names()]
    d_ref = np.array([e["d_ref_m"] for e in entries])
    err = (np.array([e["rest_m"] for e in entries]) - true_rest_at(robot, hidden, channels, d_ref)) * 1e3
    fit = cal.doc["fit"]
    note(f"tenslab calibrate --port on the AVR image (relax plant, seed {seed}, short schedule): {seconds:.1f} s, "
         f"rest error max {np.abs(err).max():.2f} mm; held-out rms {fit['rms_holdout_nominal_m'] * 1e3:.2f} -> "
         f"{fit['rms_holdout_calibrated_m'] * 1e3:.2f} mm ({_lag_said(_worst_lag_ms(said()))})")
    assert fit["rms_holdout_calibrated_m"] < fit["rms_holdout_nominal_m"] / 1.5
    assert np.abs(err).max() < 3.0
