"""Calibration end to end: calibrate the simulated robot, then run an experiment with that
calibration on the same robot. The driver loads the calibration's actuator conversions, the
solver predicts with its springs, the manifest records it, and predictions get closer to
what the firmware measures."""

import json

import numpy as np
import pandas as pd
from click.testing import CliRunner
from conftest import note
from runner_helpers import experiment_text, write_experiment

from tenslab.cli import main
from tenslab.experiments.loader import load_experiment
from tenslab.runner import session
from tenslab.sim import SimConfig

SEED = 5


def deformation_error(run_path) -> float:
    """rms over the edges of (mean measured - predicted) while settled in the deformation stage, m.

    Averaging the readings of the hold takes the 1 mm sensor noise down, so what remains is
    the model's error."""
    df = pd.read_parquet(run_path / "samples.parquet")
    held = df[(df.stage == "deformation") & (df.phase == "settle")]
    held = held[held.poll >= held.poll.max() - 20]  # the last readings: at rest
    per_edge = held.groupby("edge").agg(measured=("measured_m", "mean"), predicted=("predicted_m", "first"))
    return float(np.sqrt(np.mean((per_edge.measured - per_edge.predicted) ** 2)))


def test_a_calibrated_run_predicts_what_the_robot_measures(tmp_path):
    url = f"sim://six-rod?seed={SEED}&speed=1.0&watchdog=30&name=cal-e2e"
    cal = tmp_path / "cal.toml"
    result = CliRunner().invoke(main, ["calibrate", "--port", url, "--robot", "six-rod", "--out", str(cal),
                                       "--ramp-speed", "100", "--settle", "0", "--repeats", "4",
                                       "--dir", str(tmp_path / "sessions")])
    assert result.exit_code == 0, result.output
    errors = {}
    for name, extra in (("nominal", ""), ("calibrated", 'calibration = "cal.toml"')):
        text = experiment_text(url, hold=0.6, poll=0.02, tol=0.01).replace(
            'robot = "six-rod"', f'robot = "six-rod"\n{extra}')
        exp = load_experiment(write_experiment(tmp_path, text, f"{name}.toml"))
        out = session.start(exp, runs_dir=tmp_path / f"runs-{name}")
        assert out.status == "completed", out.reason
        errors[name] = deformation_error(out.run.path)
        manifest = json.loads((out.run.path / "manifest.json").read_text())
        if name == "calibrated":
            entry = manifest["experiment"]["calibration"]
            assert entry["firmware_serial"] == f"SIM-six-rod-{SEED:04d}" and len(entry["sha256"]) == 64
            assert exp.true_actuation is not None  # predictions at the true actuator lengths
        else:
            assert manifest["experiment"]["calibration"] is None
    note(f"\nTable 2 policy on the simulated six-rod (seed {SEED}), rms of mean measured - predicted: "
         f"nominal {errors['nominal'] * 1e3:.2f} mm, calibrated {errors['calibrated'] * 1e3:.2f} mm")
    assert errors["calibrated"] < 0.5 * errors["nominal"]

    # tenslab move --calibration: lengths are true lengths, through the fitted conversions
    moved = CliRunner().invoke(main, ["move", "--port", url, "--calibration", str(cal), "--ramp-speed", "100",
                                      "1-5=25", "--json"])
    assert moved.exit_code == 0, moved.output
    edge = json.loads(moved.output)["edges"]["1-5"]
    # read back through the same conversion: one reading of a position sensor with noise sigma
    # SimConfig.position_noise (2e-5 m), so 5 sigma (a false alarm once in ~2 million) is the
    # tolerance; a move that ignored the calibration would be off by the offset checked below
    tolerance = 5 * SimConfig().position_noise
    assert abs(edge["d_m"] - 0.25) < tolerance
    from tenslab.calibration.files import driver_calibrations, load_calibration
    from tenslab.robots import load_robot
    robot = load_robot("six-rod")
    conversion = driver_calibrations(load_calibration(cal), robot)[robot.parse_edge("1-5")]
    assert abs(conversion.offset_m) > 5 * tolerance  # so the firmware was sent other units than 25 cm nominal
