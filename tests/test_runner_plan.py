"""The plan (messages, stages, chaining, resuming) and dry runs against the solver alone."""

import csv

import numpy as np
import pytest
from conftest import paper_path
from runner_helpers import experiment_text, write_experiment
from runner_helpers import report_rows as _report_rows

from tenslab.experiments.loader import load_experiment
from tenslab.policies import load_policy
from tenslab.relax import relax
from tenslab.runner.compare import error_percent, summary
from tenslab.runner.plan import plan
from tenslab.runner.session import dry_run


def _messages(experiment, done=frozenset()):
    """Drive a plan with no machinery at all: (kind, unit key, stage, part) of every message."""
    gen = plan(experiment, done)
    out, reply = [], None
    while True:
        try:
            msg = gen.send(reply)
        except StopIteration:
            return out
        out.append((msg.kind, msg.unit.key, msg.stage, msg.part))
        reply = None


STEPS = ['chain = ["table2-mgmc-co", "table1-oc"]\nrecover = false', 'policy = "table1-co"']


def test_a_chain_deforms_once_per_policy_and_a_step_without_recovery_chains_into_the_next(tmp_path):
    exp = load_experiment(write_experiment(tmp_path, experiment_text("none", STEPS, source="manual").replace(
        'source = "manual"', 'source = "manual"\nfile = "table3"')))
    msgs = _messages(exp)
    held = ["predict", "command", "settle", "measure", "compare"]
    expected = [("begin", "1.1.1", None, 0)]
    expected += [(k, "1.1.1", "rest", 0) for k in held]
    expected += [(k, "1.1.1", "deformation", 1) for k in held]
    expected += [(k, "1.1.1", "deformation", 2) for k in held]
    expected += [("end", "1.1.1", None, 0), ("begin", "2.1.1", None, 0)]
    expected += [(k, "2.1.1", "deformation", 1) for k in held]  # no rest stage: step 1 did not recover
    expected += [(k, "2.1.1", "recovery", 0) for k in held]
    expected += [("end", "2.1.1", None, 0)]
    assert msgs == expected


def test_a_resumed_plan_skips_the_steps_done_and_starts_from_rest(tmp_path):
    exp = load_experiment(write_experiment(tmp_path, experiment_text("none", STEPS, source="manual").replace(
        'source = "manual"', 'source = "manual"\nfile = "table3"')))
    msgs = _messages(exp, done=frozenset({"1.1.1"}))
    assert msgs[0] == ("begin", "2.1.1", None, 0)
    assert msgs[1] == ("predict", "2.1.1", "rest", 0)  # the robot's state is unknown: bring it to neutral


def test_repeat_makes_one_unit_per_repeat(tmp_path):
    exp = load_experiment(write_experiment(tmp_path, experiment_text("none", 'policy = "table1-co"\nrepeat = 3',
                                                                     source="manual").replace(
        'source = "manual"', 'source = "manual"\nfile = "table3"')))
    assert [u.key for u in exp.units] == ["1.1.1", "1.2.1", "1.3.1"]


def test_dry_run_predicts_what_the_solver_predicts_and_measures_nothing():
    exp = load_experiment("table3")
    out = dry_run(exp)
    assert out.run is None
    policy = load_policy("table2-mgmc-co")
    expected = relax(exp.robot, policy.d, policy.start_positions)[0].lengths
    rows = _report_rows(out.report)
    assert len(rows) == exp.robot.n_edges
    for e, name in enumerate(exp.robot.edge_names()):
        assert rows[name][1] == pytest.approx(expected[e] * 100, abs=0.005)
        assert rows[name][0] == pytest.approx(policy.d[e] * 100, abs=0.05)
    assert "No measurement" in out.report


def test_dry_run_of_the_manual_table3_compares_with_the_papers_measurements():
    """Measured column = the paper's Table 3 as typed in; error % computed as the paper does."""
    exp = load_experiment("table3-manual")
    out = dry_run(exp)
    with open(paper_path("table3_edge_lengths.csv"), newline="") as f:
        table = list(csv.DictReader(f))
    paper = {r["edge"]: float(r["measured_cm"]) for r in table}
    rows = _report_rows(out.report)
    for r in table:  # the paper's own columns, shown beside (measure.reference = "table3")
        assert rows[r["edge"]][4:] == [float(r["simulated_cm"]), float(r["measured_cm"])]
    policy = load_policy("table2-mgmc-co")
    predicted = relax(exp.robot, policy.d, policy.start_positions)[0].lengths
    errors = []
    for e, name in enumerate(exp.robot.edge_names()):
        d_cm, pred_cm, meas_cm, err = rows[name][:4]
        assert meas_cm == pytest.approx(paper[name], abs=1e-9)
        expected = abs(paper[name] / 100 - predicted[e]) / predicted[e] * 100
        assert err == pytest.approx(expected, abs=0.005)
        errors.append(expected)
    # the paper's max error is 5.25 % (against its own simulation); tenslab's prediction is as close
    assert max(errors) == pytest.approx(5.02, abs=0.05)
    assert f"max {max(errors):.2f}" in out.report


def test_ground_scene_dry_run_predicts_each_landing_as_the_next_parts_base():
    exp = load_experiment("forward-roll")
    records = []

    class Keep:
        def handle(self, r):
            records.append(r)

    dry_run(exp, sinks=[Keep()])
    deformations = [r for r in records if r["kind"] == "prediction" and r["stage"] == "deformation"]
    assert len(deformations) == 6
    for r in deformations:
        assert r["heuristic_m"] < 0  # every deformation tips the robot: the GCoM left the base
    strikes = [r for r in records if r["kind"] == "event" and r["stage"] == "strike"]
    bases = [sorted(exp.robot.label(v) for v in p.base) for u in exp.units for p in u.parts]
    landed = [sorted(r["data"]["polygon"]) for r in strikes]
    assert landed[:-1] == bases[1:]  # each strike lands where the next part starts
    kinds = [r["data"]["kind"] for r in strikes]
    assert kinds == ["open_triangle", "closed_triangle"] * 3  # three COC steps
    assert not any(r["kind"] == "sample" for r in records)


def test_error_percent_and_summary_are_the_papers():
    measured, predicted = np.array([43.2, 44.6, np.nan]), np.array([43.1, 43.3, 42.0])
    e = error_percent(measured, predicted)
    np.testing.assert_allclose(e[:2], [0.1 / 43.1 * 100, 1.3 / 43.3 * 100])
    assert np.isnan(e[2])
    s = summary(e)
    assert s["n_edges"] == 2 and s["max_percent"] == pytest.approx(1.3 / 43.3 * 100)
    assert s["rms_percent"] == pytest.approx(np.sqrt(np.mean(e[:2] ** 2)))


def test_ground_scene_recording_holds_the_base_the_gcom_and_the_heuristic(tmp_path):
    """The paper's hand measurements, no robot: the ground scene logs what form-finding does not."""
    from runner_helpers import recording_entities, recording_scalars, recording_values

    from tenslab.runner import session
    text = experiment_text("none", source="manual").replace(
        'source = "manual"', 'source = "manual"\nfile = "table3"\n\n[scene]\nmodel = "ground"')
    exp = load_experiment(write_experiment(tmp_path, text))
    out = session.start(exp, runs_dir=tmp_path / "runs")
    assert out.status == "completed", out.reason
    path = out.run.path / "recording.rrd"
    entities = recording_entities(path)
    assert {"/robot/ground/base", "/robot/ground/axis", "/robot/ground/gcom", "/robot/ground/gcom_measured",
            "/robot/measured/cables"} <= set(entities)
    (prediction,) = [r for r in out.run.records() if r["kind"] == "prediction" and r["stage"] == "deformation"]
    heuristic = recording_scalars(path)["/heuristic/predicted"]
    assert prediction["heuristic_m"] * 100 in heuristic[:, 1]
    assert prediction["heuristic_m"] < 0  # the Table 2 policy tips the robot over its base edge
    # the drawing agrees with the heuristic: on the ground plane (z = 0, x along the rotation axis)
    # the GCoM lies |heuristic| from the axis
    at = prediction["seq"]
    (axis,) = [v for q, v in recording_values(path, "/robot/ground/axis", "LineStrips3D:strips") if q == at]
    (gcom,) = [v for q, v in recording_values(path, "/robot/ground/gcom", "Points3D:positions") if q == at]
    (a, b), (g,) = np.array(axis[0]), np.array(gcom)
    assert a[1] == pytest.approx(b[1], abs=1e-6) and g[2] == 0.0
    assert abs(g[1] - a[1]) == pytest.approx(abs(prediction["heuristic_m"]), abs=1e-5)
    measured = recording_scalars(path)["/heuristic/measured"][:, 1]
    assert len(measured) == 1 and measured[0] < 0  # the hand-measured shape tips too


def test_a_mocap_run_compares_the_captured_lengths_and_draws_the_capture(tmp_path):
    """Node positions captured (here: the predicted shape, moved and with 2 mm of noise) -> lengths, errors."""
    from runner_helpers import recording_values

    from tenslab.runner import session
    exp0 = load_experiment("table3")
    policy = load_policy("table2-mgmc-co")
    shape = relax(exp0.robot, policy.d, policy.start_positions)[0]
    rng = np.random.default_rng(5)
    x = shape.positions @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]) + [2.0, 1.0, 0.3]
    x = x + rng.normal(0, 0.002, x.shape)
    rows = "".join(f"{exp0.robot.label(n)},{x[n, 0]:.17g},{x[n, 1]:.17g},{x[n, 2]:.17g}\n" for n in range(12))
    (tmp_path / "capture.csv").write_text("node,x_m,y_m,z_m\n" + rows)
    text = experiment_text("none", source="mocap").replace('source = "mocap"', 'source = "mocap"\nfile = "capture.csv"')
    out = session.start(load_experiment(write_experiment(tmp_path, text)), runs_dir=tmp_path / "runs")
    assert out.status == "completed"
    (comparison,) = [r for r in out.run.records() if r["kind"] == "comparison"]  # deformation only: one frame
    captured = np.linalg.norm(x[exp0.robot.edges[:, 1]] - x[exp0.robot.edges[:, 0]], axis=1)
    np.testing.assert_allclose(comparison["measured_m"], captured, rtol=1e-12)
    np.testing.assert_allclose(comparison["error_percent"], np.abs(captured - shape.lengths) / shape.lengths * 100)
    assert comparison["source"] == "mocap" and comparison["max_percent"] < 2.0
    (drawn,) = recording_values(out.run.path / "recording.rrd", "/robot/measured/rods", "LineStrips3D:strips")
    drawn_rods = np.array(drawn[1])  # the capture itself, moved onto the prediction: rods of 65 cm
    np.testing.assert_allclose(np.linalg.norm(drawn_rods[:, 1] - drawn_rods[:, 0], axis=1), 0.65, atol=0.01)


def test_a_calibration_file_changes_the_springs_the_solver_predicts_with(tmp_path):
    (tmp_path / "cal.toml").write_text('[calibration]\nformat = "tenslab-calibration"\nformat_version = 1\n'
                                       'kind = "bench"\nrobot = "six-rod"\n\n[springs."*"]\n'
                                       'k_N_per_m = 1300.0\nl0_m = 0.040\n')
    text = experiment_text("none", source="manual").replace(
        'source = "manual"', 'source = "manual"\nfile = "table3"').replace(
        'robot = "six-rod"', 'robot = "six-rod"\ncalibration = "cal.toml"')
    exp = load_experiment(write_experiment(tmp_path, text))
    assert exp.calibration["file"].endswith("cal.toml") and len(exp.calibration["sha256"]) == 64
    np.testing.assert_array_equal(exp.robot.spring_k, 1300.0)
    policy = load_policy("table2-mgmc-co")
    expected = relax(exp.robot.with_springs(1300.0, 0.040), policy.d, policy.start_positions)[0].lengths
    nominal = relax(exp.robot.with_springs(1193.0, 0.038), policy.d, policy.start_positions)[0].lengths
    rows = _report_rows(dry_run(exp).report)
    got = np.array([rows[name][1] for name in exp.robot.edge_names()]) / 100
    np.testing.assert_allclose(got, expected, atol=5e-5)
    assert np.abs(expected - nominal).max() > 1e-3  # the calibration makes a visible difference


def test_a_failing_display_is_dropped_and_logged_and_the_run_goes_on(tmp_path):
    from tenslab.runner import session

    class Broken:
        def handle(self, r):
            if r["kind"] == "prediction":
                raise RuntimeError("viewer gone")

    text = experiment_text("none", source="manual").replace('source = "manual"', 'source = "manual"\nfile = "table3"')
    out = session.start(load_experiment(write_experiment(tmp_path, text)), runs_dir=tmp_path / "runs",
                        progress=Broken())
    assert out.status == "completed"
    (failed,) = [r for r in out.run.records() if r["kind"] == "sink_failed"]
    assert failed["sink"] == "Broken" and "viewer gone" in failed["error"]
    assert sum(r["kind"] == "comparison" for r in out.run.records()) == 1


def test_standing_scene_predicts_the_shape_under_its_own_weight(tmp_path):
    """scene.model = "standing": the prediction is the robot standing on the policy's base
    under gravity (relax scene gravity + ground), not the free-floating shape."""
    from tenslab.policies.replay import replay
    from tenslab.relax.scene import Scene, place_on

    manual = experiment_text("none", ['policy = "table1-oc"'], source="manual").replace(
        'source = "manual"', 'source = "manual"\nfile = "table3"')
    free = dry_run(load_experiment(write_experiment(tmp_path, manual)))
    standing = dry_run(load_experiment(write_experiment(tmp_path, manual + '\n[scene]\nmodel = "standing"\n')))
    policy = load_policy("table1-oc")
    rep = replay(policy)
    x0 = place_on(rep.result.positions, rep.heuristic.base(0))
    expected = relax(policy.robot, policy.d, x0, scene=Scene(gravity=True, ground=True))[0].lengths
    free_rows, standing_rows = _report_rows(free.report), _report_rows(standing.report)
    names = policy.robot.edge_names()
    moved = max(abs(standing_rows[n][1] - free_rows[n][1]) for n in names)
    assert moved > 0.5  # cm: the weight matters
    for e, name in enumerate(names):
        assert standing_rows[name][1] == pytest.approx(expected[e] * 100, abs=0.005)
