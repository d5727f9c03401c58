"""The runner on the MuJoCo plant (`physics=mujoco`): the robot rolls, the host follows it from
the ground contacts it reads over real pyserial (STAT gnd=), the recording shows it on the floor."""

import numpy as np
from _drivers_support import fresh_sims  # noqa: F401 - fixture
from runner_helpers import experiment_text, recording_entities, sim_url, write_experiment

from tenslab.drivers import connect
from tenslab.experiments.loader import load_experiment
from tenslab.policies import load_policy
from tenslab.runner import session
from tenslab.runner.robot import sim_start_url


def test_the_co_step_rolls_the_robot_on_the_plant_and_the_host_follows_it(tmp_path):
    """table2-mgmc-co tips the six-rod off its base (2,7,9) (docs/rolling.md: on the plant it rolls
    on over (2,9,11) into (2,8,11)); the run's stances start on the policy's base, leave it, and
    the distance travelled is that of a roll or two of a robot ~30 cm across (5 to 60 cm)."""
    # watchdog 3 s: on a machine shared with the whole suite the host's heartbeat has been late by
    # more than the default 1 s while the plant steps (the firmware then latches WDOG, a safe stop)
    url = sim_url(physics="mujoco", watchdog=3)
    exp = load_experiment(write_experiment(tmp_path, experiment_text(url, timeout=8.0)))
    assert "base=2,7,9" in sim_start_url(exp)  # set down on the policy's base, not the first polygon
    out = session.start(exp, runs_dir=tmp_path / "runs")
    assert out.status == "completed", out.reason
    stances = [r for r in out.run.records() if r["kind"] == "stance"]
    assert sorted(stances[0]["nodes"]) == [2, 7, 9]
    assert len(stances) >= 2 and sorted(stances[-1]["nodes"]) != [2, 7, 9]
    travelled = stances[-1]["travelled_m"]
    print(f"stances {[r['nodes'] for r in stances]}, travelled {travelled * 100:.1f} cm")
    assert 0.05 < travelled < 0.6
    world = np.array(stances[-1]["positions_m"])
    assert np.allclose(np.sort(world[:, 2])[:3], 0.0, atol=1e-9)  # the shape stands on the floor there
    assert "## On the floor" in out.report and "rolls" in out.report
    entities = recording_entities(out.run.path / "recording.rrd")
    assert {"/robot/floor", "/robot/track"} <= set(entities)


def test_the_plant_reports_its_ground_contacts_and_stands_on_the_base_asked_for(fresh_sims):  # noqa: F811
    six = load_policy("table1-oc").robot
    with connect(sim_url(physics="mujoco", base="2,9,11")) as driver:
        ground = driver.status().ground
    assert sorted(six.label(n) for n in ground) == [2, 9, 11]


def test_a_base_that_is_not_a_polygon_is_one_line(fresh_sims):  # noqa: F811
    import pytest

    from tenslab.errors import TenslabError
    with pytest.raises(TenslabError, match=r"base=1,2,3: not a polygon"):
        connect(sim_url(physics="mujoco", base="1,2,3"))
    with pytest.raises(TenslabError, match=r"only with physics=mujoco"):
        connect(sim_url(base="2,9,11"))
