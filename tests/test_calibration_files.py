"""Calibration files: atomic writes, loading checks, and applying a calibration to the robot."""

import os

import numpy as np
import pytest

from tenslab.calibration.files import (CalibrationFileError, apply_calibration, file_sha256, in_robot_document,
                                       load_calibration, save_calibration, write_atomic)
from tenslab.calibration.fit import InRobotFit, Identifiability, Data, nominal_prior
from tenslab.relax import relax
from tenslab.robots import load_robot


def fake_fit(robot, rest_shift, k_factor):
    """An InRobotFit with known values (what the fit returns is tested in test_calibration_inrobot)."""
    n = robot.n_edges
    ident = Identifiability(rest_se=np.full(n, 2e-4), logk_se=np.full(n, 0.01), rest_identified=np.ones(n, bool),
                            logk_identified=np.r_[np.ones(n - 1, bool), False], scale_identified=False,
                            singular_values=np.ones(2 * n - 1), null_directions=[], weakest=[], chi2_per_dof=1.0,
                            se_inflation=1.0)
    prior = nominal_prior(robot)
    data = Data(d=np.zeros((1, n)), lengths=np.zeros((1, n)), length_se=1e-3, tensions=None, tension_se=np.nan,
                length_sigma=1e-3, sigma_source="test")
    return InRobotFit(robot=robot, prior=prior, rest=prior.l0_sum + rest_shift, logk=np.log(k_factor), ident=ident,
                      data_fit=data, rms={"fit": {"nominal": 2e-3, "prior": 2e-3, "calibrated": 5e-4}},
                      not_identified=["overall stiffness scale"], n_poses={"fit": 1, "holdout": 0}, n_readings=1,
                      seconds=0.1, nfev=1, rounds=1, tension_data=False)


@pytest.fixture
def six_cal(tmp_path):
    robot = load_robot("six-rod")
    rng = np.random.default_rng(0)
    shift, factor = rng.uniform(-3e-3, 3e-3, robot.n_edges), rng.uniform(0.95, 1.05, robot.n_edges)
    doc = in_robot_document(fake_fit(robot, shift, factor), {"firmware_serial": "SN-42", "data_sha256": "ab" * 32})
    path = tmp_path / "cal.toml"
    digest = save_calibration(doc, path)
    return robot, shift, factor, path, digest


def test_saved_file_loads_and_hash_matches(six_cal):
    robot, shift, factor, path, digest = six_cal
    cal = load_calibration(path)
    assert cal.sha256 == digest == file_sha256(path)
    head = cal.header
    assert head["robot"] == "six-rod" and head["firmware_serial"] == "SN-42" and head["kind"] == "in-robot"
    assert head["tenslab_version"] and head["date"] and head["data_sha256"] == "ab" * 32
    last = cal.doc["edges"][robot.edge_name(robot.n_edges - 1)]
    assert last["k_identified"] == "no" and "k_eff_se_N_per_m" not in last  # unknown: left out, not guessed
    assert last["zero_offset_separated"] is False and "zero_offset_se_m" not in last


def test_apply_calibration_makes_the_solver_predict_with_it(six_cal):
    robot, shift, factor, path, _ = six_cal
    cal = load_calibration(path)
    calibrated = apply_calibration(robot, cal)
    assert np.allclose(calibrated.k_eff, robot.k_eff * factor, rtol=1e-12)
    assert np.allclose(calibrated.l0_sum, robot.l0_sum + shift, atol=1e-15)
    d = np.tile(robot.d_neutral, (3, 1)) - np.array([[0.0], [0.02], [0.05]])
    with_cal = relax(calibrated, d, tol=1e-9)
    by_hand = relax(robot, d, tol=1e-9, k_eff=robot.k_eff * factor, l0_sum=robot.l0_sum + shift)
    assert np.abs(with_cal.lengths - by_hand.lengths).max() < 1e-10
    # offsets=False: the driver corrects its commands, the model keeps the springs' own l0
    springs_only = apply_calibration(robot, cal, offsets=False)
    assert np.allclose(springs_only.l0_sum, robot.l0_sum) and np.allclose(springs_only.k_eff, calibrated.k_eff)
    assert calibrated.name.startswith("six-rod+cal:")


def test_calibration_for_another_robot_is_refused(six_cal):
    cal = load_calibration(six_cal[3])
    with pytest.raises(CalibrationFileError, match="not 'twelve-rod'"):
        apply_calibration(load_robot("twelve-rod"), cal)


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('format = "tenslab-calibration"', 'format = "other"'), "not a tenslab calibration"),
    (lambda t: t.replace("format_version = 1", "format_version = 9"), "format_version"),
    (lambda t: t.replace('kind = "in-robot"', 'kind = "guess"'), "calibration.kind"),
    (lambda t: t.replace("rest_m = ", "rest_x = ", 1), "rest_m' is missing"),
    (lambda t: t.replace("k_eff_N_per_m = ", "k_eff_N_per_m = -", 1), "not a positive number"),
    (lambda t: t + "\n[[[", "not valid TOML"),
])
def test_malformed_files_are_named(six_cal, edit, message):
    path = six_cal[3]
    path.write_text(edit(path.read_text()))
    with pytest.raises(CalibrationFileError, match=message):
        load_calibration(path)


def test_missing_edge_is_named(six_cal):
    robot, _, _, path, _ = six_cal
    import tomllib
    doc = tomllib.loads(path.read_text())
    del doc["edges"]["1-5"]
    save_calibration(doc, path)
    with pytest.raises(CalibrationFileError, match="lacks edge"):
        apply_calibration(robot, load_calibration(path))


def test_write_atomic_replaces_whole_file_and_leaves_no_temp(tmp_path):
    path = tmp_path / "cal.toml"
    path.write_text("old")
    write_atomic(path, "new contents")
    assert path.read_text() == "new contents"
    assert os.listdir(tmp_path) == ["cal.toml"]

    with pytest.raises(TypeError):
        write_atomic(path, 12345)  # not str or bytes: fails before replacing
    assert path.read_text() == "new contents" and os.listdir(tmp_path) == ["cal.toml"]


def test_relax_cli_predicts_with_a_calibration(six_cal):
    import json
    from click.testing import CliRunner
    from tenslab.cli import main
    robot, shift, factor, path, digest = six_cal
    runner = CliRunner()
    args = ["relax", "--robot", "six-rod", "--policy", "table2-mgmc-co", "--json", "--tol", "1e-9"]
    nominal = json.loads(runner.invoke(main, args).output)
    result = runner.invoke(main, args + ["--calibration", str(path)])
    assert result.exit_code == 0, result.output
    calibrated = json.loads(result.output)
    from tenslab.policies import load_policy
    policy = load_policy("table2-mgmc-co")
    expected = relax(robot, policy.d, policy.start_positions, tol=1e-9, k_eff=robot.k_eff * factor,
                     l0_sum=robot.l0_sum + shift).lengths[0]
    got = np.array([calibrated["edges"][name]["length_m"] for name in robot.edge_names()])
    assert np.abs(got - expected).max() < 1e-9
    assert calibrated["robot"] == f"six-rod+cal:{digest[:8]}"
    moved = max(abs(calibrated["edges"][n]["length_m"] - nominal["edges"][n]["length_m"]) for n in robot.edge_names())
    assert moved > 5e-4  # the calibration changed the prediction


def test_manifest_entry_names_file_and_hash(six_cal):
    from tenslab.calibration.files import manifest_entry
    entry = manifest_entry(load_calibration(six_cal[3]))
    assert entry["sha256"] == six_cal[4] and entry["firmware_serial"] == "SN-42" and entry["kind"] == "in-robot"
