"""Calibration files: atomic writes, loading checks, and applying a calibration to the robot."""

import os

import numpy as np
import pytest

from tenslab.calibration.files import (
    CalibrationFileError,
    apply_calibration,
    file_sha256,
    in_robot_document,
    load_calibration,
    save_calibration,
)
from tenslab.calibration.fit import Data, Identifiability, InRobotFit, nominal_prior, reference_d
from tenslab.fileio import write_atomic
from tenslab.relax import relax
from tenslab.robots import load_robot


def fake_fit(robot, rest_shift, k_factor, gain=None):
    """An InRobotFit with known values (what the fit returns is tested in test_calibration_inrobot)."""
    n = robot.n_edges
    yes = np.ones(n, bool)
    se = {"rest": np.full(n, 2e-4), "logk": np.full(n, 0.01), "gain": np.full(n, 0.002 if gain is not None else np.nan),
          "tgain": np.full(n, np.nan), "toffset": np.full(n, np.nan)}
    identified = {"rest": yes, "logk": np.r_[np.ones(n - 1, bool), False], "gain": yes if gain is not None else ~yes,
                  "tgain": ~yes, "toffset": ~yes}
    ident = Identifiability(se=se, identified=identified, singular_values=np.ones(2 * n - 1), null_directions=[],
                            weakest=[], chi2_per_dof=1.0, se_inflation=1.0)
    prior = nominal_prior(robot)
    data = Data(d=np.zeros((1, n)), lengths=np.zeros((1, n)), length_se=1e-3, tensions=None, tension_se=np.nan,
                length_sigma=1e-3, sigma_source="test")
    params = {"rest": prior.l0_sum + rest_shift, "logk": np.log(k_factor),
              "gain": np.zeros(n) if gain is None else gain, "tgain": np.zeros(n), "toffset": np.zeros(n)}
    return InRobotFit(robot=robot, prior=prior, params=params, d_ref=reference_d(robot), ident=ident, data_fit=data,
                      rms={"fit": {"nominal": 2e-3, "prior": 2e-3, "calibrated": 5e-4}},
                      not_identified=["overall stiffness scale"], scale_from="nominal",
                      n_poses={"fit": 1, "holdout": 0}, n_readings=1, seconds=0.1, nfev=1, rounds=1)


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
    calibrated = apply_calibration(robot, cal, offsets=True)
    assert np.allclose(calibrated.k_eff, robot.k_eff * factor, rtol=1e-12)
    assert np.allclose(calibrated.l0_sum, robot.l0_sum + shift, atol=1e-15)
    d = np.tile(robot.d_neutral, (3, 1)) - np.array([[0.0], [0.02], [0.05]])
    with_cal = relax(calibrated, d, tol=1e-9)
    by_hand = relax(robot, d, tol=1e-9, k_eff=robot.k_eff * factor, l0_sum=robot.l0_sum + shift)
    assert np.abs(with_cal.lengths - by_hand.lengths).max() < 1e-10
    # by default the springs are physical (for true lengths: the driver corrects its commands)
    springs_only = apply_calibration(robot, cal)
    assert np.allclose(springs_only.l0_sum, robot.l0_sum) and np.allclose(springs_only.k_eff, calibrated.k_eff)
    assert calibrated.name == "six-rod"  # the calibration's identity is in the Model, not the name (issue 11)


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
    got = np.array([calibrated["edges"][name]["length_m"] for name in robot.edge_names()])
    # a calibrated driver: the lengths are true, only the springs change
    expected = relax(robot, policy.d, policy.start_positions, tol=1e-9, k_eff=robot.k_eff * factor).lengths[0]
    assert np.abs(got - expected).max() < 1e-9
    assert calibrated["robot"] == "six-rod"
    assert calibrated["calibration"]["sha256"] == digest and calibrated["calibration"]["file"] == str(path)
    moved = max(abs(calibrated["edges"][n]["length_m"] - nominal["edges"][n]["length_m"]) for n in robot.edge_names())
    assert moved > 1e-4  # the calibration changed the prediction
    # a nominal driver: the zero offsets shift every rest length too
    result = runner.invoke(main, args + ["--calibration", str(path), "--nominal-driver"])
    got = np.array([json.loads(result.output)["edges"][name]["length_m"] for name in robot.edge_names()])
    expected = relax(robot, policy.d, policy.start_positions, tol=1e-9, k_eff=robot.k_eff * factor,
                     l0_sum=robot.l0_sum + shift).lengths[0]
    assert np.abs(got - expected).max() < 1e-9


def test_manifest_entry_names_file_and_hash(six_cal):
    from tenslab.calibration.files import manifest_entry
    entry = manifest_entry(load_calibration(six_cal[3]))
    assert entry["sha256"] == six_cal[4] and entry["firmware_serial"] == "SN-42" and entry["kind"] == "in-robot"


def test_conversions_with_gains(tmp_path):
    """A fitted gain and offset become driver conversions that turn commands into true lengths."""
    import json
    import math
    robot = load_robot("twelve-rod")
    rng = np.random.default_rng(2)
    n = robot.n_edges
    shift, gain = rng.uniform(-2e-3, 2e-3, n), rng.uniform(-0.01, 0.01, n)
    used = [{"radius_m": 0.010, "zero_m": 0.08, "counts_per_rev": 4096, "newton_per_mA": 0.1,
             "current_offset_mA": 20.0}] * n
    fit = fake_fit(robot, shift, np.ones(n), gain=gain)
    doc = in_robot_document(fit, {"conversions": json.dumps(used)})
    path = tmp_path / "cal.toml"
    save_calibration(doc, path)
    cal = load_calibration(path)
    d = rng.uniform(robot.d_min, robot.d_max, (4, n))
    from tenslab.calibration.files import driver_conversions, true_actuation
    true = true_actuation(cal, robot, d)
    assert np.allclose(true, d + shift + gain * (d - reference_d(robot)))
    # the corrected spool conversion maps encoder counts to the true length of what was commanded
    for e, conv in enumerate(driver_conversions(cal, robot)):
        old, new = used[e], conv
        def per_count(c):
            return 2 * math.pi * c["radius_m"] / c["counts_per_rev"]
        counts = (d[:, e] - old["zero_m"]) / per_count(old)  # what the nominal driver sent for d
        assert np.allclose(new["zero_m"] + per_count(new) * counts, true[:, e], atol=1e-12)
    with pytest.raises(CalibrationFileError, match="actuator gain"):
        apply_calibration(robot, cal, offsets=True)


def test_tension_conversion_correction():
    from tenslab.calibration.files import corrected_conversion
    used = {"radius_m": 0.01, "zero_m": 0.08, "counts_per_rev": 4096, "newton_per_mA": 0.1, "current_offset_mA": 20.0}
    entry = {"zero_offset_m": 0.0, "d_ref_m": 0.12, "gain": 0.0, "tension_reading_gain": 1.04,
             "tension_reading_offset_N": 0.3}
    new = corrected_conversion(entry, used)
    current = np.array([25.0, 120.0, 400.0])
    reading = used["newton_per_mA"] * (current - used["current_offset_mA"])
    true = (reading - 0.3) / 1.04  # reading = gain * true + offset
    assert np.allclose(new["newton_per_mA"] * (current - new["current_offset_mA"]), true)


@pytest.mark.parametrize("key, value, shown, allowed", [
    ("spring_l0_m", [1e300, 0.038], "1e+300", "0.0001 .. 0.5 m"),  # the overflow: a 67 cm slack edge
    ("spring_k_N_per_m", [1193.0, 5e7], "50000000.0", "1 .. 100000 N/m"),
    ("k_eff_N_per_m", 1e-3, "0.001", "1 .. 100000 N/m"),
    ("rest_m", 3.0, "3.0", "0.0001 .. 1 m"),
    ("zero_offset_m", 0.2, "0.2", "-0.05 .. 0.05 m"),
    ("gain", -0.9, "-0.9", "-0.5 .. 0.5"),
    ("d_ref_m", 40.0, "40.0", "0.001 .. 1 m"),
])
def test_values_outside_physical_bounds_are_named(six_cal, key, value, shown, allowed):
    """Issue 10 item 15: an absurd finite value is refused, naming file, key, value and range."""
    import tomllib
    robot, _, _, path, _ = six_cal
    doc = tomllib.loads(path.read_text())
    doc["edges"]["1-5"][key] = value
    save_calibration(doc, path)
    with pytest.raises(CalibrationFileError) as err:
        load_calibration(path)
    text = str(err.value)
    assert text.startswith(f"{path}: key 'edges.1-5.{key}': {shown} is outside the physical range {allowed}"), text
    assert "\n" not in text


def test_driver_conversion_and_bench_values_are_bounded(six_cal, tmp_path):
    import tomllib

    from tenslab.calibration.bench import fit_spring
    from tenslab.calibration.files import bench_document
    robot, _, _, path, _ = six_cal
    doc = tomllib.loads(path.read_text())
    doc["edges"]["1-5"]["driver"] = {"metres_per_unit": 1e-6, "offset_m": 0.0}
    save_calibration(doc, path)
    load_calibration(path)  # a sane conversion loads
    doc["edges"]["1-5"]["driver"]["metres_per_unit"] = 5.0
    save_calibration(doc, path)
    with pytest.raises(CalibrationFileError, match=r"edges\.1-5\.driver\.metres_per_unit': 5\.0 is outside"):
        load_calibration(path)

    length = np.linspace(0.03, 0.06, 40)
    fit = fit_spring(length, 1193.0 * np.maximum(length - 0.038, 0), n_bootstrap=5)
    bench = bench_document([fit])
    bench["springs"]["*"]["l0_m"] = 1e300
    bench_path = tmp_path / "bench.toml"
    save_calibration(bench, bench_path)
    with pytest.raises(CalibrationFileError, match=r"key 'springs\.\*\.l0_m': 1e\+300 is outside the physical range"):
        load_calibration(bench_path)


@pytest.mark.parametrize("unknown", [[], ["overall stiffness scale: nothing in the data sets it"]])
def test_fit_summary_names_units_and_never_an_empty_list(unknown, capsys):
    """Issue 10 item 17: the offset column has its unit; "not identified" is never followed by nothing."""
    import dataclasses

    from tenslab.cli.calibrate_cmd import _print_fit
    robot = load_robot("six-rod")
    fit = dataclasses.replace(fake_fit(robot, np.full(robot.n_edges, 1e-3), np.ones(robot.n_edges)),
                              not_identified=unknown)
    _print_fit(fit, in_robot_document(fit))
    lines = capsys.readouterr().out.splitlines()
    header = next(line for line in lines if line.split()[:1] == ["edge"])
    # no bench l0 in the prior: the fit cannot tell the zero offset from l0, so no offset column
    assert "offset" not in header and "+1.00" not in lines[2]
    # with a bench l0 for every spring the offset is identified: its column, with its unit
    prior = dataclasses.replace(fit.prior, spring_l0_se=np.full_like(fit.prior.spring_l0, 1e-5))
    separated = dataclasses.replace(fit, prior=prior)
    _print_fit(separated, in_robot_document(separated))
    lines = capsys.readouterr().out.splitlines()
    header = next(line for line in lines if line.split()[:1] == ["edge"])
    assert "offset mm" in header
    assert lines[2].split()[3] == "+1.00"  # edge 1's zero offset, 1 mm, under that header
    if unknown:
        assert lines[-2].startswith("not identified (kept at the prior") and lines[-1] == f"  - {unknown[0]}"
    else:
        assert lines[-1] == "not identified: nothing (the data pin every fitted parameter)"
