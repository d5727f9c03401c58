"""Bench spring fit: recovery of hidden k and l0 from noisy data with outliers, refusals, files, CLI."""

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from conftest import note

from tenslab.calibration.bench import BenchFitError, fit_bench_file, fit_spring
from tenslab.calibration.files import apply_calibration, bench_prior, load_calibration
from tenslab.calibration.synthetic import bench_samples, hidden_parameters
from tenslab.calibration.tables import DataFileError
from tenslab.cli import main
from tenslab.robots import load_robot


def write_csv(path, length_m, force_n, length_unit="mm", force_unit="N", extra=None):
    scale = {"m": 1.0, "cm": 100.0, "mm": 1000.0}[length_unit]
    fscale = {"N": 1.0, "kN": 1e-3}[force_unit]
    frame = pd.DataFrame({f"length_{length_unit}": np.asarray(length_m) * scale,
                          f"force [{force_unit}]": np.asarray(force_n) * fscale, **(extra or {})})
    frame.to_csv(path, index=False)
    return path


@pytest.mark.parametrize("robot_name", ["six-rod", "twelve-rod"])
def test_bench_fit_recovers_hidden_springs(robot_name):
    """Acceptance: k within 2 %, l0 within 1 mm, from noisy samples with 5 % gross outliers."""
    robot = load_robot(robot_name)
    truth = hidden_parameters(robot, seed=3)
    worst_k, worst_l0 = 0.0, 0.0
    note("")
    for e in range(4):
        k, l0 = truth.spring_k[e, 0], truth.spring_l0[e, 0]
        length, force = bench_samples(k, l0, seed=100 + e)
        fit = fit_spring(length, force, spring=robot.edge_name(e))
        k_err, l0_err = fit.k / k - 1.0, fit.l0 - l0
        note(f"{robot_name} spring {fit.spring}: k {fit.k:.1f} (true {k:.1f}, error {k_err:+.2%}, se {fit.k_se:.1f}) "
              f"l0 {fit.l0 * 1e3:.2f} mm (true {l0 * 1e3:.2f}, error {l0_err * 1e3:+.3f} mm, se {fit.l0_se * 1e3:.3f}); "
              f"{fit.n_outliers} outliers flagged")
        assert abs(k_err) < 0.02 and abs(l0_err) < 1e-3
        # the bootstrap errors are honest: the truth lies within 4 of them
        assert abs(fit.k - k) < 4 * fit.k_se and abs(l0_err) < 4 * fit.l0_se
        assert fit.n_outliers >= 2  # 4 gross outliers were planted; the robust fit sees them
        worst_k, worst_l0 = max(worst_k, abs(k_err)), max(worst_l0, abs(l0_err))
    note(f"{robot_name}: worst k error {worst_k:.2%}, worst l0 error {worst_l0 * 1e3:.3f} mm")


def test_robust_loss_matters():
    """Plain least squares on the same data misses k by more than the robust fit does."""
    from scipy import optimize
    length, force = bench_samples(1200.0, 0.038, seed=7, outlier_fraction=0.1, outlier_force=30.0)
    robust = fit_spring(length, force)
    plain = optimize.least_squares(lambda p: p[0] * np.maximum(length - p[1], 0) - force, [1000.0, 0.035]).x
    print(f"k: robust {robust.k:.1f}, plain {plain[0]:.1f}, true 1200.0")
    assert abs(robust.k / 1200 - 1) < 0.01
    assert abs(plain[0] / 1200 - 1) > abs(robust.k / 1200 - 1)


def test_known_l0_fits_k_alone_without_transition():
    length, force = bench_samples(800.0, 0.038, seed=2, slack_below=-0.005)  # every sample taut
    with pytest.raises(BenchFitError, match="no slack-to-taut transition"):
        fit_spring(length, force)
    fit = fit_spring(length, force, l0=0.038)
    assert fit.l0_fixed and fit.l0 == 0.038 and fit.l0_se == 0.0
    assert abs(fit.k / 800 - 1) < 0.02


@pytest.mark.parametrize("case, message", [
    ("nan", "NaN"),
    ("few", "only 4 samples"),
    ("all_slack", "all slack"),
    ("few_taut", "too few points above l0"),
])
def test_refuses_data_that_cannot_support_a_fit(case, message):
    length, force = bench_samples(1000.0, 0.04, seed=1, outlier_fraction=0.0)
    if case == "nan":
        force[5] = np.nan
    elif case == "few":
        length, force = length[-4:], force[-4:]
    elif case == "all_slack":
        length = np.linspace(0.030, 0.039, 30)
        force = np.random.default_rng(0).normal(0, 0.05, 30)
    elif case == "few_taut":
        length = np.concatenate([np.linspace(0.030, 0.0399, 30), [0.041, 0.043, 0.045]])
        force = 1000 * np.maximum(length - 0.04, 0)
    with pytest.raises(BenchFitError, match=message):
        fit_spring(length, force)


def test_units_in_header_are_converted(tmp_path):
    length, force = bench_samples(1193.0, 0.038, seed=4)
    si = fit_bench_file(write_csv(tmp_path / "si.csv", length, force, "m", "N"))[0]
    other = fit_bench_file(write_csv(tmp_path / "mm.csv", length, force, "mm", "kN"))[0]
    assert other.k == pytest.approx(si.k, rel=1e-6) and other.l0 == pytest.approx(si.l0, abs=1e-9)


def test_several_springs_in_one_file(tmp_path):
    (l1, f1), (l2, f2) = bench_samples(1150.0, 0.037, seed=5), bench_samples(1240.0, 0.039, seed=6)
    ids = ["1-5/1"] * len(l1) + ["1-5/2"] * len(l2)
    path = write_csv(tmp_path / "two.csv", np.r_[l1, l2], np.r_[f1, f2], extra={"spring": ids})
    fits = fit_bench_file(path)
    assert [f.spring for f in fits] == ["1-5/1", "1-5/2"]
    assert abs(fits[0].k / 1150 - 1) < 0.02 and abs(fits[1].k / 1240 - 1) < 0.02


@pytest.mark.parametrize("header, message", [
    ({"length_mm": [1.0] * 10, "force": [1.0] * 10}, "has no unit"),
    ({"length_kg": [1.0] * 10, "force_N": [1.0] * 10}, "not a length unit"),
    ({"len_mm": [1.0] * 10, "force_N": [1.0] * 10}, "no column 'length'"),
    ({"length_mm": ["a"] * 10, "force_N": [1.0] * 10}, "not a number"),
])
def test_wrong_columns_or_units_are_named(tmp_path, header, message):
    path = tmp_path / "bad.csv"
    pd.DataFrame(header).to_csv(path, index=False)
    with pytest.raises(DataFileError, match=message):
        fit_bench_file(path)


def test_cli_writes_calibration_and_plot(tmp_path):
    length, force = bench_samples(1193.0, 0.038, seed=8)
    csv = write_csv(tmp_path / "cord.csv", length, force)
    out, png = tmp_path / "bench.toml", tmp_path / "fit.png"
    result = CliRunner().invoke(main, ["calibrate", "bench", str(csv), "--out", str(out), "--plot", str(png)])
    print(result.output)
    assert result.exit_code == 0, result.output
    assert "k = " in result.output and "bootstrap" in result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    cal = load_calibration(out)
    spring = cal.doc["springs"]["*"]
    assert abs(spring["k_N_per_m"] / 1193 - 1) < 0.02 and abs(spring["l0_m"] - 0.038) < 1e-3
    assert cal.header["data_sha256"] and cal.header["tenslab_version"]
    # '*' applies to every spring of the robot; the solver then predicts with it
    robot = load_robot("six-rod")
    calibrated = apply_calibration(robot, cal)
    assert np.allclose(calibrated.spring_k, spring["k_N_per_m"])
    assert np.allclose(calibrated.spring_l0, spring["l0_m"])
    prior = bench_prior(robot, cal)
    assert prior.l0_measured.all() and prior.k_measured.all()


@pytest.mark.parametrize("case", ["nan", "all_slack", "wrong_unit"])
def test_cli_bad_data_is_an_error_and_writes_nothing(tmp_path, case):
    length, force = bench_samples(1193.0, 0.038, seed=9)
    unit = "mm"
    if case == "nan":
        length[3] = np.nan
    elif case == "all_slack":
        force = np.zeros_like(force)
    path = write_csv(tmp_path / "data.csv", length, force, unit)
    if case == "wrong_unit":
        path.write_text(path.read_text().replace("length_mm", "length_furlong"))
    out = tmp_path / "bench.toml"
    result = CliRunner().invoke(main, ["calibrate", "bench", str(path), "--out", str(out), "--plot",
                                       str(tmp_path / "p.png")])
    print(result.output)
    assert result.exit_code != 0 and result.output.startswith("Error: ")
    assert "Traceback" not in result.output
    assert not out.exists() and not (tmp_path / "p.png").exists()
    assert not list(tmp_path.glob(".*.tmp"))
