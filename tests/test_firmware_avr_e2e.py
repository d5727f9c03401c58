"""The ATmega2560 image in the loop, end to end (issue 20, item 3): `tenslab firmware serve
--target avr` (the image in simavr at 115200 baud of wire time, on tenslab's plant) in one
process, and tenslab's own commands against its port in others, as a lab would type them:
`tenslab run forward-roll` on the MuJoCo plant, `tenslab estop --port` stopping a run, `tenslab
calibrate --port`. (Table 3
and the conformance suite against the image: tests/test_firmware_avr.py.) Skipped, naming the
Debian packages, where avr-gcc, avr-libc or simavr are missing.

The harness warns on stderr when the machine is so busy that simavr fell behind real time
(`... ms behind real time`): a run that failed while it warned is run once more, saying so."""

import re
import time

import numpy as np
import pytest
from conftest import note
from test_firmware_native_e2e import (
    _folder,
    _run,
    _summary_max,
    calibrate_short,
    estop_during_a_run,
    rolled_forward,
    serving,
)

from tenslab.firmware import build as fwbuild

MISSING = fwbuild.avr_missing()
pytestmark = pytest.mark.skipif(MISSING is not None, reason=f"ATmega2560 image not testable here: {MISSING}")

# the shipped runs' simulated robot (seed 1, 0.1 m/s) with the lab's default 1 s watchdog
SERVE = ("--target", "avr", "--seed", "1", "--speed", "0.1")
AVR = "tenslab-c/0.1.0+avr"  # HELLO fw= of the ATmega2560 image (firmware/src/avr/board.h)
BEHIND = re.compile(r"(\d+) ms behind real time")


@pytest.fixture
def serve(tmp_path):
    """serve(*options) -> (its port, its stderr so far as a function): `tenslab firmware serve`."""
    yield from serving(tmp_path)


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
    rolls, cm = rolled_forward(report)
    note(f"tenslab run forward-roll on the AVR image (MuJoCo plant, seed 1): {seconds:.1f} s, {rolls} rolls, "
         f"{cm:.1f} cm, max error {_summary_max(report):.2f} % ({_lag_said(lag)})")
    assert rolls >= 3 and cm > 50  # three COC steps: it rolled forward over the floor, stance by stance


def test_estop_stops_a_run_on_the_avr_image(serve, tmp_path):
    port, said = serve(*SERVE)
    answered, latched, first, later, refused = estop_during_a_run(port, tmp_path)
    assert "ESTOP" in latched  # the image itself holds the latch, and nothing moves
    assert np.abs(first - later).max() <= 110  # still: at most one step of its 10-bit potentiometer (~107 um)
    assert (refused.code, refused.name) == (6, "ESTOP")
    note(f"tenslab estop --port on the AVR image: returned after {answered * 1000:.0f} ms "
         f"({_lag_said(_worst_lag_ms(said()))})")


def test_calibrate_against_the_avr_image(serve, tmp_path):
    # the short schedule of the native build's test (3 random poses, 2 held out, 4 readings a pose)
    seed = 1
    port, said = serve(*SERVE)
    seconds, fit, err = calibrate_short(port, tmp_path, AVR, seed, why=lambda: _lag_said(_worst_lag_ms(said())))
    note(f"tenslab calibrate --port on the AVR image (relax plant, seed {seed}, short schedule): {seconds:.1f} s, "
         f"rest error max {np.abs(err).max():.2f} mm; held-out rms {fit['rms_holdout_nominal_m'] * 1e3:.2f} -> "
         f"{fit['rms_holdout_calibrated_m'] * 1e3:.2f} mm ({_lag_said(_worst_lag_ms(said()))})")
    assert fit["rms_holdout_calibrated_m"] < fit["rms_holdout_nominal_m"] / 1.5
    assert np.abs(err).max() < 3.0
