"""Landings checked (issue 21 item 1): what a step is predicted to land on against the stance the
robot reached, in the journal, report.md, the dashboard and the run's output; `policy roll`'s
`lands_as_file` and `tip_s`; `policy check --physics mujoco`."""

import io
import json

import numpy as np
import pytest
from click.testing import CliRunner
from runner_helpers import experiment_text, recording_entities, sim_url, write_experiment

from tenslab.cli import main
from tenslab.experiments.loader import load_experiment
from tenslab.policies import load_policy
from tenslab.relax import relax
from tenslab.runner import session
from tenslab.runner.landing import facing_down
from tenslab.runner.progress import Progress
from tenslab.sim.imu import standing_reading


def run(*args):
    return CliRunner().invoke(main, list(args))


def test_policy_roll_says_table2_does_not_land_as_its_file_says_and_when_it_tips():
    out = json.loads(run("policy", "roll", "table2-mgmc-co", "--json").output)
    assert out["lands_as_file"] is False and out["expected_landing"] == [2, 9, 11]
    assert sorted(out["rest_base"]) == [2, 8, 11]
    # it tips during the 5 s ramp (PLANT.md's outside model: on (2,7,9) up to 60 % of the ramp)
    assert 2.0 < out["tip_s"] < 5.0


def test_policy_roll_with_a_recovery_lands_as_its_file_says():
    out = json.loads(run("policy", "roll", "table2-mgmc-co", "--recover-s", "1", "--json").output)
    assert out["lands_as_file"] is True and out["tip_s"] is not None


def test_a_policy_that_never_leaves_its_base_has_no_tip_time_and_no_file_landing():
    out = json.loads(run("policy", "roll", "neutral-six-rod", "--ramp-s", "1", "--settle-s", "1", "--json").output)
    assert out["tip_s"] is None and out["lands_as_file"] is None


def test_policy_check_on_the_plant_fails_where_the_plant_disagrees_with_the_file():
    bad = run("policy", "check", "table2-mgmc-co", "--physics", "mujoco")
    assert bad.exit_code == 1
    assert "on the plant (friction 0.8, ramp 5 s) it comes to rest on [2, 8, 11], the file says it lands on " \
           "[2, 9, 11]" in bad.output
    good = run("policy", "check", "table1-oc", "--physics", "mujoco", "--json")
    assert good.exit_code == 0, good.output
    out = json.loads(good.output)
    assert out["ok"] and out["plant"]["lands_as_file"] is True and out["plant"]["tip_s"] > 0
    assert run("policy", "check", "table2-mgmc-co").exit_code == 0  # the solver alone still agrees with the file


@pytest.mark.parametrize("policy", ["table2-mgmc-co", "table4-mgmc-pd"])
def test_the_imu_names_the_polygon_a_shape_stands_on(policy):
    """Without ground contacts the IMU's "up" picks the polygon facing the floor, for every outer
    polygon of the robot (the shape standing there, read by the simulated IMU)."""
    pol = load_policy(policy)
    robot = pol.robot
    shape = relax(robot, pol.d, pol.start_positions).positions[0]
    for base in (p for group in robot.polygons.values() for p in group):
        imu = standing_reading(robot, shape, base)
        assert facing_down(robot, shape, imu.specific_force) == tuple(base)
    assert facing_down(robot, shape, np.zeros(3)) is None


def test_a_run_on_the_plant_checks_the_landing_everywhere_a_person_looks(tmp_path):
    """table2-mgmc-co on the plant: its file says (2,9,11), the robot rolls on into (2,8,11)."""
    url = sim_url(physics="mujoco", watchdog=3)
    exp = load_experiment(write_experiment(tmp_path, experiment_text(url, timeout=8.0)))
    stream = io.StringIO()
    out = session.start(exp, runs_dir=tmp_path / "runs", progress=Progress(len(exp.units), stream, live=False))
    assert out.status == "completed", out.reason
    landings = [r for r in out.run.records() if r["kind"] == "landing"]
    assert len(landings) == 1
    landing = landings[0]
    assert landing["predicted"] == [2, 9, 11] and landing["predicted_by"] == "file"
    assert sorted(landing["reached"]) == [2, 8, 11] and landing["reached_by"] == "ground contacts"
    assert landing["agrees"] is False
    assert "| step | policy | predicted landing | reached | agrees |" in out.report
    assert "| 1.1.1 | table2-mgmc-co | (2,9,11) (file) | (2,8,11) (ground contacts) | **NO** |" in out.report
    warnings = [line for line in stream.getvalue().splitlines() if "WARNING" in line]
    assert len(warnings) == 1 and "landed on the closed_triangle [2, 8, 11]" in warnings[0] \
        and "[2, 9, 11]" in warnings[0]
    assert not [r for r in out.run.records() if r["kind"] == "sink_failed"]  # the dashboard kept up
    assert "/robot/track/landings" in set(recording_entities(out.run.path / "recording.rrd"))
    import tenslab.sim
    from tenslab.runner.robot import sim_start_url
    tenslab.sim.discard(sim_start_url(exp))


def test_in_the_dynamic_scene_the_plants_roll_is_the_prediction_and_the_run_agrees_with_it(tmp_path):
    """The dynamic scene predicts the step on the plant (it rolls on into (2,8,11)); the simulated
    robot on the plant goes there too: predicted by the plant, reached, agreeing."""
    url = sim_url(physics="mujoco", watchdog=3)
    extra = '\n[scene]\nmodel = "dynamic"\nfriction = 0.8\nramp_s = 1.0\n'
    exp = load_experiment(write_experiment(tmp_path, experiment_text(url, timeout=8.0, extra=extra)))
    out = session.start(exp, runs_dir=tmp_path / "runs")
    assert out.status == "completed", out.reason
    (landing,) = [r for r in out.run.records() if r["kind"] == "landing"]
    assert landing["predicted_by"] == "plant" and sorted(landing["predicted"]) == [2, 8, 11]
    assert sorted(landing["reached"]) == [2, 8, 11] and landing["agrees"] is True
    assert "| 1.1.1 | table2-mgmc-co | (2,8,11) (plant) | (2,8,11) (ground contacts) | yes |" in out.report
    import tenslab.sim
    from tenslab.runner.robot import sim_start_url
    tenslab.sim.discard(sim_start_url(exp))
