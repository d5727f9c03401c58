"""In-robot fit on a solver-simulated robot with seeded hidden parameters (the stand-in for
tenslab.sim until it lands): recovery, identifiability, held-out error, refusals."""

import dataclasses

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import note

from tenslab.calibration.bench import fit_spring
from tenslab.calibration.files import bench_document, bench_prior, load_calibration, save_calibration
from tenslab.calibration.fit import (
    EdgeModel,
    InRobotFitError,
    Stance,
    choose_stance,
    fit_recording,
    full_layout,
    identifiability,
    prepare_data,
    reference_d,
)
from tenslab.calibration.record import DriverMeasurer, load_recording, record
from tenslab.calibration.schedule import build_schedule, safe_box
from tenslab.calibration.synthetic import SolverMeasurer, bench_samples, hidden_parameters
from tenslab.calibration.tables import DataFileError
from tenslab.cli import main
from tenslab.relax import relax
from tenslab.robots import load_robot

REPEATS = 5


def simulate(robot_name, seed=1, tensions=False, schedule=None):
    robot = load_robot(robot_name)
    truth = hidden_parameters(robot, seed)
    measurer = SolverMeasurer(robot, truth, seed=seed, tensions=tensions)
    rec = record(robot, schedule or build_schedule(robot), measurer, repeats=REPEATS)
    return robot, truth, measurer, rec


@pytest.fixture(scope="module")
def six():
    robot, truth, measurer, rec = simulate("six-rod")
    return robot, truth, measurer, rec, fit_recording(rec)


@pytest.fixture(scope="module")
def twelve():
    robot, truth, measurer, rec = simulate("twelve-rod", tensions=True)
    return robot, truth, measurer, rec, fit_recording(rec)


def calibrated_lengths(robot, fit, d):
    return relax(robot, d, tol=1e-9, k_eff=fit.k_eff, l0_sum=fit.rest_lengths(d) - d).lengths


def report(name, robot, truth, measurer, rec, fit):
    rest_err = (fit.rest - truth.rest_at(fit.d_ref)) * 1e3
    hold = rec.select("holdout")
    vs_truth = np.sqrt(np.mean((calibrated_lengths(robot, fit, rec.d[hold]) - measurer.exact(rec.d[hold]).lengths) ** 2))
    row = fit.rms["holdout"]
    note(f"\n{name}: {fit.n_poses['fit']} fit poses, {fit.n_poses['holdout']} held out, {REPEATS} readings; "
          f"{fit.nfev} evaluations, {fit.seconds:.1f} s")
    note(f"  effective rest length error: max {np.abs(rest_err).max():.2f} mm, rms "
          f"{np.sqrt(np.mean(rest_err ** 2)):.2f} mm; largest standard error {fit.ident.se['rest'].max() * 1e3:.2f} mm")
    note(f"  held-out rms predicted - measured (mean of {REPEATS} readings): nominal {row['nominal'] * 1e3:.2f} mm, "
          f"calibrated {row['calibrated'] * 1e3:.2f} mm: {row['nominal'] / row['calibrated']:.1f}x; "
          f"calibrated vs noise-free truth {vs_truth * 1e3:.2f} mm")
    for text in fit.not_identified:
        note(f"  not identified: {text[:150]}")
    return rest_err


def within(fit, block, error, sigmas=4.0):
    """Errors of the identified parameters of a block within `sigmas` standard errors."""
    ok = fit.ident.identified[block]
    return bool(np.all(np.abs(error[ok]) < sigmas * fit.ident.se[block][ok]))


def test_six_rod_recovers_rest_lengths_and_cuts_error(six):
    robot, truth, measurer, rec, fit = six
    rest_err = report("six-rod (lengths only)", *six)
    assert fit.ident.identified["rest"].all()
    assert np.abs(rest_err).max() < 2.0  # acceptance: every effective rest length within 2 mm
    assert within(fit, "rest", rest_err / 1e3)
    row = fit.rms["holdout"]
    assert row["nominal"] / row["calibrated"] >= 3.0  # acceptance: held-out error cut 3x
    # relative stiffness: against the truth's, both relative to their geometric means
    rel_true = np.log(truth.k_eff / robot.k_eff)
    rel_true -= rel_true.mean()
    ok = fit.ident.identified["logk"]
    note(f"  relative stiffness identified on {ok.sum()} of {robot.n_edges} edges; max error "
          f"{np.abs(fit.logk - rel_true)[ok].max():.2%}")
    assert ok.sum() >= robot.n_edges // 2 and within(fit, "logk", fit.logk - rel_true)
    assert not fit.ident.identified["gain"].any()  # linear actuators: no gain fitted by default


def test_six_rod_names_what_lengths_cannot_tell(six):
    fit = six[-1]
    text = " | ".join(fit.not_identified)
    assert "overall stiffness scale" in text
    assert "zero offset vs spring l0" in text
    assert np.exp(np.mean(fit.logk)) == pytest.approx(1.0, abs=1e-9)  # the scale is the prior's, not a guess


def test_twelve_rod_with_spool_tensions(twelve):
    robot, truth, measurer, rec, fit = twelve
    rest_err = report("twelve-rod (lengths + spool tension readings)", *twelve)
    assert fit.ident.identified["rest"].all() and np.abs(rest_err).max() < 2.0
    assert within(fit, "rest", rest_err / 1e3)
    row = fit.rms["holdout"]
    assert row["nominal"] / row["calibrated"] >= 3.0
    # tension readings give k times each motor's current constant; the constants are taken as
    # right on average, so the truth is compared in that gauge (its own mean tension gain)
    gauge = np.mean(np.log(truth.tension_gain))
    k_err = fit.k_eff / truth.k_eff - 1
    note(f"  absolute k_eff error: max {np.abs(k_err).max():.2%} (of which the current constants' mean "
          f"{gauge:+.2%}); standard errors up to {np.nanmax(fit.k_eff_se / fit.k_eff):.2%}")
    assert np.abs(k_err).max() < 0.05
    assert within(fit, "logk", fit.logk - np.log(truth.k_eff / robot.k_eff) - gauge)
    # the conversions: spool radius (gain) and the tension reading's gain and offset
    for block, error in (("gain", fit.params["gain"] - truth.gain),
                         ("tgain", fit.params["tgain"] - (np.log(truth.tension_gain) - gauge)),
                         ("toffset", fit.params["toffset"] - truth.tension_offset)):
        ok = fit.ident.identified[block]
        note(f"  {block}: identified on {ok.sum()} of {robot.n_edges} edges, max error {np.abs(error[ok]).max():.3g}, "
              f"largest standard error {fit.ident.se[block][ok].max():.3g}")
        assert ok.all() and within(fit, block, error)
    text = " | ".join(fit.not_identified)
    assert "motor-current constants" in text and "overall stiffness scale:" not in text


def test_twelve_rod_lengths_only():
    """Without tension readings: rest lengths within 2 mm; what lengths cannot fix is named."""
    robot, truth, measurer, rec = simulate("twelve-rod")
    fit = fit_recording(rec)
    rest_err = report("twelve-rod (lengths only)", robot, truth, measurer, rec, fit)
    assert fit.ident.identified["rest"].all() and np.abs(rest_err).max() < 2.0
    row = fit.rms["holdout"]
    assert row["nominal"] / row["calibrated"] >= 3.0
    text = " | ".join(fit.not_identified)
    assert "overall stiffness scale" in text and "zero offset vs spring l0" in text
    # spool radii (gains, +-1 %) are weakly seen by lengths alone: those not identified are named, kept at 0
    unseen = ~fit.ident.identified["gain"]
    note(f"  gain not identified on {unseen.sum()} of {robot.n_edges} edges")
    assert np.all(fit.params["gain"][unseen] == 0.0)
    assert (not unseen.any()) or "gain of" in text
    assert within(fit, "gain", fit.params["gain"] - truth.gain)


def test_uniform_stiffness_scale_is_an_exact_null_direction(six):
    """Physics behind the report: scaling every k leaves the shape; the Jacobian finds it unaided."""
    robot, truth, measurer, rec, fit = six
    d = rec.d[:5]
    base = relax(robot, d, tol=1e-10, k_eff=truth.k_eff, l0_sum=truth.rest_at(d))
    scaled = relax(robot, d, tol=1e-10, k_eff=1.37 * truth.k_eff, l0_sum=truth.rest_at(d))
    print(f"\nmax length change when every k is scaled by 1.37: {np.abs(scaled.lengths - base.lengths).max():.1e} m")
    assert np.abs(scaled.lengths - base.lengths).max() < 1e-9
    # without the gauge the Jacobian's singular values must show the null direction unaided
    data = prepare_data(rec, "fit")
    model = EdgeModel(robot, data.d, fit.prior.k_eff, reference_d(robot))
    raw = np.concatenate([fit.params[b] for b in fit.params])
    ident = identifiability(robot, model, data, raw, full_layout(robot.n_edges, False, np.zeros(robot.n_edges, bool), None))
    print(f"null directions found: {ident.null_directions}")
    assert len(ident.null_directions) == 1
    assert "ln k" in ident.null_directions[0] and "rest" not in ident.null_directions[0]
    assert np.isinf(ident.se["logk"]).all() and not ident.identified["logk"].any()
    assert ident.identified["rest"].all()


def test_poor_schedule_reports_instead_of_guessing():
    """Three poses cannot fix 24 relative stiffnesses: they are named and left at the prior."""
    robot = load_robot("six-rod")
    full = build_schedule(robot)
    few = type(full)(d=full.d[[0, 1, 30, 31, -1]], sets=("fit",) * 4 + ("holdout",),
                     labels=("neutral", "edge 1-5", "random 5", "random 6", "holdout"), margin=full.margin, seed=0)
    robot, truth, measurer, rec = simulate("six-rod", schedule=few)
    fit = fit_recording(rec)
    bad = ~fit.ident.identified["logk"]
    print(f"\nfour poses: relative stiffness not identified on {bad.sum()} of 24 edges; rest not identified on "
          f"{(~fit.ident.identified['rest']).sum()}")
    assert bad.sum() >= 12
    assert np.all(fit.logk[bad] == 0.0)
    assert any(t.startswith("ln k of") for t in fit.not_identified)


def test_bench_prior_separates_zero_offsets(tmp_path):
    """With every spring's l0 and k from the bench, zero offsets and absolute k come out."""
    robot, truth, measurer, rec = simulate("six-rod", seed=2)
    fits = []
    for e in range(robot.n_edges):
        for s in range(robot.springs_per_edge):
            length, force = bench_samples(truth.spring_k[e, s], truth.spring_l0[e, s], seed=1000 + 2 * e + s)
            fits.append(fit_spring(length, force, spring=f"{robot.edge_name(e)}/{s + 1}", n_bootstrap=20))
    path = tmp_path / "bench.toml"
    save_calibration(bench_document(fits, robot_name=robot.name), path)
    prior = bench_prior(robot, load_calibration(path))
    fit = fit_recording(rec, prior)
    offset_err = (fit.rest - prior.l0_sum - truth.zero_offset) * 1e3
    k_err = fit.k_eff / truth.k_eff - 1
    note(f"\nbench prior: zero offset error max {np.abs(offset_err).max():.2f} mm; absolute k error max "
          f"{np.abs(k_err).max():.2%}; not identified: {fit.not_identified}")
    assert np.abs(offset_err).max() < 2.0
    assert np.abs(k_err).max() < 0.03
    assert not any("zero offset" in t or "stiffness scale" in t for t in fit.not_identified)


def test_schedule_is_safe_and_deterministic():
    for name in ("six-rod", "twelve-rod"):
        robot = load_robot(name)
        sched = build_schedule(robot, seed=4)
        low, high = safe_box(robot)
        assert np.all(sched.d >= low - 1e-15) and np.all(sched.d <= high + 1e-15)
        assert np.array_equal(sched.d, build_schedule(robot, seed=4).d)
        assert not np.array_equal(sched.d, build_schedule(robot, seed=5).d)
        fit_poses = sched.d[np.array(sched.sets) == "fit"]
        assert len(fit_poses) == 2 * robot.n_edges + 1
        held = sched.d[np.array(sched.sets) == "holdout"]
        assert not any(np.allclose(h, f) for h in held for f in fit_poses)
        assert any(label.startswith("policy ") for label in sched.labels)


def test_driver_measurer_runs_the_schedule_on_the_simulated_robot():
    """DriverMeasurer drives tenslab's own RobotDriver over real pyserial to the simulated
    twelve-rod (sim://): each pose is commanded in schedule order and reached before it is read,
    the lengths are the robot's (its hidden springs), and the tensions come from the motor
    currents through each edge's present conversion, not clipped at zero."""
    from tenslab import sim as sim_mod
    from tenslab.drivers.edges import SpoolCalibration
    from tenslab.drivers.robot import connect

    robot = load_robot("twelve-rod")
    url = "sim://twelve-rod?seed=3&speed=0.2&timescale=20&watchdog=20&current_noise=0&name=inrobot-measurer"
    sim_mod.discard(url)
    sim = sim_mod.attach(url)
    sched = build_schedule(robot, n_random=1, n_holdout_random=1, holdout_policies=())
    sched = type(sched)(d=sched.d[[0, 1, -1]], sets=("fit", "fit", "holdout"), labels=sched.labels[:3],
                        margin=sched.margin, seed=0)
    truth = []  # after each command returns: the robot's true actuator lengths and its shape

    def settled(_seconds):  # DriverMeasurer's settle wait, between the command and the reads
        true_d = sim.true_d()
        truth.append((true_d, sim.firmware.twin.equilibrium(true_d)))

    try:
        # edge 0's conversion claims a zero-tension current above anything the motor draws: its
        # tensions must come out negative, as read, not clipped at zero as the driver's own are
        high = {0: SpoolCalibration(current_offset_mA=2000.0)}
        with connect(url, robot, calibrations=high) as driver:
            dm = DriverMeasurer(driver, ramp_speed=0.05, settle_s=0.0, sleep=settled)
            rec = record(robot, sched, dm, repeats=3)
            conversions = dm.conversions()
            edges = driver.edges
    finally:
        sim_mod.discard(url)
    assert rec.lengths.shape == (len(sched), 3, robot.n_edges) and len(truth) == len(sched)
    hidden = sim.firmware.hidden
    for n, (true_d, shape) in enumerate(truth):
        # commanded in order and reached: the true lengths are the schedule's through the robot's hidden map
        expected = np.array([hidden.calibration(ch).metres(edges[ch.index].to_units(sched.d[n, ch.index]))
                             for ch in sim.firmware.channels])
        np.testing.assert_allclose(true_d, expected, atol=2e-4)
        assert np.abs(rec.mean_lengths[n] - shape.lengths).max() < 3e-3  # 1 mm noise, mean of 3
    # the conversion the recording names is the driver's, and the tensions went through it unclipped
    assert conversions == [dataclasses.asdict(e.calibration) for e in edges]
    assert rec.tensions is not None and np.isfinite(rec.tensions).all()
    true_tensions = np.array([shape.tensions for _, shape in truth])
    nominal_error = np.abs(rec.tensions.mean(axis=1) - true_tensions)[:, 1:].max()
    assert nominal_error < 5.0  # the nominal conversion against the hidden one: a few N
    assert conversions[0]["current_offset_mA"] == 2000.0
    assert (rec.tensions[:, :, 0] < -100.0).all()  # 0.1 N/mA x (a few hundred mA - 2000 mA)


def test_recording_round_trip(tmp_path, six):
    robot, truth, measurer, rec, fit = six
    path = tmp_path / "rec.csv"
    digest = rec.save(path)
    back = load_recording(path, robot)
    assert back.sha256 == digest
    assert np.array_equal(back.lengths, rec.lengths) and np.array_equal(back.d, rec.d)
    assert list(back.sets) == list(rec.sets) and list(back.labels) == list(rec.labels)


def write_recording(tmp_path, case):
    robot, truth, measurer, rec = simulate("six-rod", schedule=build_schedule(
        load_robot("six-rod"), n_random=2, n_holdout_random=1))
    if case == "all_slack":
        robot, rec.d[:] = load_robot("twelve-rod"), 0.16
        rec = type(rec)(robot=robot, d=np.full((6, 48), 0.16), lengths=np.full((6, REPEATS, 48), 0.1),
                        tensions=None, sets=np.array(["fit"] * 6), labels=np.array(["x"] * 6))
    path = tmp_path / "rec.csv"
    rec.save(path)
    text = path.read_text()
    if case == "nan":
        lines = text.splitlines()
        lines[10] = ",".join(lines[10].split(",")[:-1] + ["nan"])
        text = "\n".join(lines) + "\n"
    elif case == "mm_as_m":
        import pandas as pd
        frame = pd.read_csv(path, comment="#")
        frame["length_m"] *= 1000
        text = frame.to_csv(index=False)
    elif case == "few":
        import pandas as pd
        frame = pd.read_csv(path, comment="#")
        text = frame[frame["pose"] < 2].to_csv(index=False)
    elif case == "no_length":
        text = text.replace("length_m", "size_m")
    path.write_text(text)
    return path, robot


@pytest.mark.parametrize("case, message", [
    ("nan", "NaN"), ("mm_as_m", "wrong units"), ("few", "at least 3"), ("no_length", "no column 'length'"),
    ("all_slack", "every edge is slack"),
])
def test_bad_recording_is_an_error_and_writes_nothing(tmp_path, case, message):
    path, robot = write_recording(tmp_path, case)
    out = tmp_path / "cal.toml"
    result = CliRunner().invoke(main, ["calibrate", "fit", str(path), "--robot", robot.name, "--out", str(out)])
    print(result.output)
    assert result.exit_code != 0 and result.output.startswith("Error: ") and message in result.output
    assert not out.exists()


def test_cli_simulate_fit_show(tmp_path):
    data, out = tmp_path / "rec.csv", tmp_path / "cal.toml"
    runner = CliRunner()
    result = runner.invoke(main, ["calibrate", "simulate", "--robot", "six-rod", "--out", str(data), "--repeats", "3"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(main, ["calibrate", "fit", str(data), "--robot", "six-rod", "--out", str(out)])
    print(result.output)
    assert result.exit_code == 0, result.output
    assert "holdout poses: nominal" in result.output
    assert "not identified" in result.output and "overall stiffness scale" in result.output
    cal = load_calibration(out)
    assert cal.header["data_sha256"] == load_recording(data, load_robot("six-rod")).sha256
    result = runner.invoke(main, ["calibrate", "show", str(out)])
    assert result.exit_code == 0 and "in-robot calibration of six-rod" in result.output


def test_edges_without_length_sensors_and_glitches(six):
    """Three edges without a length sensor and three gross glitches: the fit uses what there is."""
    robot, truth, measurer, rec, _ = six
    rec = dataclasses.replace(rec, lengths=rec.lengths.copy())
    blind = [2, 11, 20]
    rec.lengths[:, :, blind] = np.nan
    rec.lengths[5, 0, 0] += 0.03  # a reading 3 cm off (30 sigma), three times
    rec.lengths[17, 2, 9] -= 0.03
    rec.lengths[40, 1, 15] += 0.03
    fit = fit_recording(rec)
    rest_err = (fit.rest - truth.rest_at(fit.d_ref)) * 1e3
    note(f"\nno length sensor on {', '.join(robot.edge_name(e) for e in blind)}: their rest error "
          f"{np.abs(rest_err[blind]).max():.2f} mm (standard error up to {fit.ident.se['rest'][blind].max() * 1e3:.2f} "
          f"mm); all edges max {np.abs(rest_err).max():.2f} mm; held-out {fit.rms['holdout']['nominal'] * 1e3:.2f} -> "
          f"{fit.rms['holdout']['calibrated'] * 1e3:.2f} mm")
    assert np.abs(rest_err[fit.ident.identified["rest"]]).max() < 2.0
    assert within(fit, "rest", rest_err / 1e3, sigmas=5.0)
    # the blind edges' rest lengths are only weakly tied to the others' lengths: named, not guessed
    assert not fit.ident.identified["rest"][blind].any()
    assert np.all(fit.rest[blind] == fit.prior.l0_sum[blind])
    assert any(t.startswith("rest of 3 edge(s)") for t in fit.not_identified)
    assert fit.rms["holdout"]["nominal"] / fit.rms["holdout"]["calibrated"] >= 3.0


def test_partial_gaps_are_refused(six):
    robot, truth, measurer, rec, _ = six
    rec = dataclasses.replace(rec, lengths=rec.lengths.copy())
    rec.lengths[3, 1, 4] = np.nan
    with pytest.raises(InRobotFitError, match=r"edge 2-7: length is NaN .* without a length sensor"):
        fit_recording(rec)


@pytest.fixture(scope="module")
def standing_six():
    """The six-rod standing on its first polygon under its weight, hidden parameters seed 1."""
    robot = load_robot("six-rod")
    truth = hidden_parameters(robot, 1)
    base = robot.polygons[next(iter(robot.polygons))][0]
    measurer = SolverMeasurer(robot, truth, seed=1, base=base)
    rec = record(robot, build_schedule(robot, n_random=12, n_holdout_random=4), measurer, repeats=REPEATS)
    return robot, truth, base, rec


def test_a_robot_on_the_floor_needs_the_standing_scene(standing_six):
    """Readings of a robot standing under its weight, with its ground contacts: the fit picks the
    standing scene by itself and recovers the rest lengths; held free-floating it cannot (the sag
    under its weight is larger than what it looks for)."""
    robot, truth, base, rec = standing_six
    assert rec.ground == [base] * len(rec.d)  # the contacts the measurer reported
    standing, free = fit_recording(rec), fit_recording(rec, scene="free")
    assert standing.stance.name == "standing" and free.stance.name == "free"
    err = {fit.stance.name: np.abs(fit.rest - truth.rest_at(fit.d_ref)).max() * 1e3 for fit in (standing, free)}
    row = standing.rms["holdout"]
    note(f"six-rod standing (solver): standing fit rest error max {err['standing']:.2f} mm, chi2/dof "
         f"{standing.ident.chi2_per_dof:.2f}, held-out {row['nominal'] * 1e3:.2f} -> {row['calibrated'] * 1e3:.2f} mm; "
         f"free fit rest error max {err['free']:.2f} mm, chi2/dof {free.ident.chi2_per_dof:.2f}")
    assert err["standing"] < 1.0 and standing.ident.chi2_per_dof < 1.5
    assert row["nominal"] / row["calibrated"] > 3.0
    assert err["free"] > 3.0 and free.ident.chi2_per_dof > 3.0


def test_ground_contacts_round_trip_and_choose_the_scene(tmp_path, standing_six, six):
    robot, truth, base, rec = standing_six
    path = tmp_path / "rec.csv"
    rec.save(path)
    text = path.read_text()
    labels = " ".join(str(robot.label(n)) for n in sorted(base))
    assert f",{labels}\n" in text  # the ground column: labels in the robot's numbering
    back = load_recording(path, robot)
    assert back.ground == rec.ground and back.sha256 == rec.sha256
    assert choose_stance(back, None) == Stance("standing", (tuple(sorted(base)),) * len(rec.d))
    free_rec = six[3]  # a recording without contacts: free unless told otherwise
    assert free_rec.ground is None and choose_stance(free_rec, "auto").name == "free"
    with pytest.raises(InRobotFitError, match="scene standing needs the nodes touching the floor"):
        choose_stance(free_rec, "standing")
    with pytest.raises(InRobotFitError, match="'bogus' is not one of auto, free, standing"):
        choose_stance(back, "bogus")
    # a pose on a side (two nodes on the floor) stands on no polygon: the standing fit leaves it out
    two = dataclasses.replace(back, ground=[base[:2]] + back.ground[1:])
    assert choose_stance(two, None).bases[0] is None
    fit = fit_recording(two)
    labels2 = ", ".join(str(robot.label(n)) for n in base[:2])
    assert fit.left_out == [f"pose 0 (neutral, fit): touching the floor with nodes {labels2}, not three of one "
                            "polygon (on a side or rocking): left out of the standing fit"]
    assert fit.n_poses["fit"] == int(rec.select("fit").sum()) - 1
    path.write_text(text.replace(f",{labels}\n", ",1 99\n", 1))
    with pytest.raises(DataFileError, match="column 'ground', data row 1: '1 99'"):
        load_recording(path, robot)
    result = CliRunner().invoke(main, ["calibrate", "fit", str(path), "--robot", "six-rod", "--scene", "bogus"])
    assert result.exit_code == 1 and result.output == "Error: --scene 'bogus' is not one of auto, free, standing\n"
