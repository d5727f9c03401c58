"""`tenslab calibrate --port` on the simulated robot of tenslab.sim, through real pyserial
(the in-process sim:// handler). The truth is the sim's own hidden parameters. The watchdog
is relaxed to 30 s: a cold numba cache once stalled the in-process sim past the default 1 s
before the first command."""

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import note

from tenslab import sim
from tenslab.calibration.files import driver_conversions, load_calibration
from tenslab.cli import main
from tenslab.robots import load_robot

SEED = 3


def true_rest_at(robot, hidden, channels, d_ref):
    """Slack length minus commanded d at d_ref under the sim's truth (nominal host conversions)."""
    out = []
    for e, (ch, true) in enumerate(zip(channels, (hidden.calibration(ch) for ch in channels))):
        if ch.kind == "spool":
            units = (d_ref[e] - ch.zero_m) / (2 * np.pi * ch.radius_m / ch.counts_per_rev)
        else:
            units = d_ref[e] / 1e-6
        out.append(true.metres(units) - d_ref[e])
    return hidden.spring_l0.sum(axis=1) + np.array(out)


@pytest.mark.parametrize("robot_name", ["six-rod", "twelve-rod"])
def test_calibrate_on_the_simulated_robot(tmp_path, robot_name):
    robot = load_robot(robot_name)
    url = f"sim://{robot_name}?seed={SEED}&speed=1.0&watchdog=30&timescale=20&name=cal-{robot_name}"
    out = tmp_path / "cal.toml"
    result = CliRunner().invoke(main, ["calibrate", "--port", url, "--robot", robot_name, "--out", str(out),
                                       "--ramp-speed", "100", "--settle", "0", "--dir", str(tmp_path / "sessions")])
    print(result.output)
    assert result.exit_code == 0, result.output
    cal = load_calibration(out)
    assert cal.header["firmware_serial"] == f"SIM-{robot_name}-{SEED:04d}"
    assert (tmp_path / "cal.data.csv").exists()  # the raw recording, kept beside the calibration
    (session,) = (tmp_path / "sessions").iterdir()  # and the session folder, its journal and the same recording
    assert (session / "recording.csv").read_text() == (tmp_path / "cal.data.csv").read_text()
    hidden = sim.hidden_parameters(robot, SEED)
    channels = sim.channel_table(robot, sim.SimConfig(seed=SEED))
    entries = [cal.doc["edges"][n] for n in robot.edge_names()]
    d_ref = np.array([e["d_ref_m"] for e in entries])
    rest = np.array([e["rest_m"] for e in entries])
    err = (rest - true_rest_at(robot, hidden, channels, d_ref)) * 1e3
    fit = cal.doc["fit"]
    ratio = fit["rms_holdout_nominal_m"] / fit["rms_holdout_calibrated_m"]
    note(f"{robot_name} on the sim: rest error max {np.abs(err).max():.2f} mm; held-out rms "
          f"{fit['rms_holdout_nominal_m'] * 1e3:.2f} -> {fit['rms_holdout_calibrated_m'] * 1e3:.2f} mm ({ratio:.1f}x)")
    assert np.abs(err).max() < 2.0 and ratio >= 3.0
    conversions = driver_conversions(cal, robot)
    assert conversions is not None  # the recording said which conversions it went through
    if robot.edge_kind == "spool":
        true = [hidden.calibration(ch) for ch in channels]
        radius = np.array([c["radius_m"] / t.radius_m - 1 for c, t in zip(conversions, true)])
        note(f"  spool radius error max {np.abs(radius).max():.2%}")
        assert np.abs(radius).max() < 0.015


def test_calibrate_on_the_plant_standing(tmp_path):
    """The MuJoCo plant (issue 12 item 6): the hidden springs inside the plant's tendons, the
    robot standing on the floor under its weight (friction 0.8, rod contact), time 20x. The
    fit sees the ground contacts (STAT gnd=), so it models each pose standing on its base
    and recovers the rest lengths; a short schedule keeps the test short."""
    robot = load_robot("six-rod")
    url = f"sim://six-rod?seed={SEED}&physics=mujoco&timescale=20&watchdog=30&name=cal-plant"
    out = tmp_path / "cal.toml"
    result = CliRunner().invoke(main, ["calibrate", "--port", url, "--robot", "six-rod", "--out", str(out),
                                       "--random", "6", "--holdout-random", "3", "--repeats", "4",
                                       "--ramp-speed", "4", "--dir", str(tmp_path / "sessions")])
    print(result.output)
    assert result.exit_code == 0, result.output
    cal = load_calibration(out)
    fit = cal.doc["fit"]
    assert fit["scene"] == "standing"  # chosen because the robot reports its ground contacts
    (session,) = (tmp_path / "sessions").iterdir()
    assert '"scene": "standing"' in (session / "manifest.json").read_text()
    header = next(line for line in (tmp_path / "cal.data.csv").read_text().splitlines() if not line.startswith("#"))
    assert header.endswith(",ground")  # each pose's contacts, kept in the recording for a re-fit
    hidden = sim.hidden_parameters(robot, SEED)
    channels = sim.channel_table(robot, sim.SimConfig(seed=SEED))
    entries = [cal.doc["edges"][n] for n in robot.edge_names()]
    d_ref = np.array([e["d_ref_m"] for e in entries])
    err = (np.array([e["rest_m"] for e in entries]) - true_rest_at(robot, hidden, channels, d_ref)) * 1e3
    ratio = fit["rms_holdout_nominal_m"] / fit["rms_holdout_calibrated_m"]
    note(f"six-rod on the plant, standing: chi2/dof {fit['chi2_per_dof']:.2f}, rest error max {np.abs(err).max():.2f} "
         f"(rms {np.sqrt(np.mean(err ** 2)):.2f}) mm; held-out rms {fit['rms_holdout_nominal_m'] * 1e3:.2f} -> "
         f"{fit['rms_holdout_calibrated_m'] * 1e3:.2f} mm ({ratio:.1f}x)")
    # as the relax twin's test above: rest lengths within 2 mm (measured 1.1 mm; 0.6 mm with 12 random
    # poses, docs/calibration.md), the held-out error cut more than 2x, and a model that fits (chi2/dof ~1)
    assert np.abs(err).max() < 2.0 and ratio > 2.0 and fit["chi2_per_dof"] < 2.0
