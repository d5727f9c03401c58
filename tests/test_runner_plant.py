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
    # every stance the firmware counted (STAT gndh=: held 50 ms, as policy roll counts them) reached
    # the host in order, also those shorter than its 50 ms polls (the ~70 ms on (2,9,11))
    import tenslab.sim
    twin = tenslab.sim.attach(sim_start_url(exp)).firmware.twin
    counted = [sorted(exp.robot.label(int(n)) for n in np.flatnonzero(mask)) for mask in twin.stances]
    seen = iter(sorted(r["nodes"]) for r in stances)
    print(f"firmware counted {twin.stance_count}: last {counted}")
    assert twin.stance_count == len(counted) >= 2  # all of them still listed (8 kept)
    assert all(any(c == s for s in seen) for c in counted), (counted, [r["nodes"] for r in stances])
    assert counted[0] == [2, 7, 9]
    tenslab.sim.discard(sim_start_url(exp))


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


def test_a_robot_on_another_base_than_the_policys_stops_the_run_naming_both(tmp_path):
    """Set down on the open triangle (2,9,11) where table2-mgmc-co starts from the closed (2,7,9):
    the host reads the contacts over real pyserial and stops before commanding the deformation."""
    url = sim_url(physics="mujoco", watchdog=3, base="2,9,11")
    exp = load_experiment(write_experiment(tmp_path, experiment_text(url, timeout=3.0)))
    assert exp.on_wrong_base == "stop"  # the default
    out = session.start(exp, runs_dir=tmp_path / "runs")
    assert out.status == "failed"
    assert out.reason.startswith("step 1.1.1 (table2-mgmc-co), part 1 (table2-mgmc-co): the robot stands on the "
                                 "open_triangle [2, 9, 11], the policy's base is the closed_triangle [2, 7, 9]")
    assert "faults.on_wrong_base" in out.reason and "set it on [2, 7, 9] and resume" in out.reason
    records = out.run.records()
    wrong = [r for r in records if r["kind"] == "wrong_base"]
    assert len(wrong) == 1 and wrong[0]["action"] == "stop" and wrong[0]["stage"] == "deformation"
    assert (wrong[0]["expected"], wrong[0]["actual"]) == ([2, 7, 9], [2, 9, 11])
    # nothing of the deformation was commanded; the robot was stopped
    assert not [r for r in records if r["kind"] == "command" and r["stage"] == "deformation"]
    assert [r for r in records if r["kind"] == "stopped"][-1]["safe_state"].startswith("emergency stop latched")
    assert "**Not on the policy's base**" in out.report and "(the run stopped)" in out.report


def test_on_wrong_base_continue_goes_on_as_planned_and_says_so(tmp_path):
    url = sim_url(physics="mujoco", watchdog=3, base="2,9,11")
    text = experiment_text(url, timeout=1.0).replace("retries = 3", "retries = 3\non_wrong_base = \"continue\"")
    out = session.start(load_experiment(write_experiment(tmp_path, text)), runs_dir=tmp_path / "runs")
    assert out.status == "completed", out.reason
    wrong = [r for r in out.run.records() if r["kind"] == "wrong_base"]
    assert [(r["expected"], r["actual"], r["action"]) for r in wrong] == [([2, 7, 9], [2, 9, 11], "continue")]
    assert "(went on as planned)" in out.report
    assert [r for r in out.run.records() if r["kind"] == "command" and r["stage"] == "deformation"]


def test_a_co_step_that_rolls_past_the_oc_policys_base_stops_the_chain(tmp_path):
    """One forward COC step (table2-mgmc-co, then table1-oc mapped onto (2,9,11), where the CO step
    lands quasi-statically): on the plant the CO step rolls on past (2,9,11) (docs/rolling.md), so
    the OC policy would act on the wrong base."""
    url = sim_url(physics="mujoco", watchdog=3)
    steps = 'primitive = "forward"\npolicies = ["table2-mgmc-co", "table1-oc"]\ncount = 1'
    text = experiment_text(url, steps, timeout=6.0)
    out = session.start(load_experiment(write_experiment(tmp_path, text)), runs_dir=tmp_path / "runs")
    records = out.run.records()
    stances = [sorted(r["nodes"]) for r in records if r["kind"] == "stance"]
    wrong = [r for r in records if r["kind"] == "wrong_base"]
    print(f"stances {stances}; {[(r['expected'], r['actual']) for r in wrong]}")
    assert out.status == "failed" and len(wrong) == 1
    assert wrong[0]["part"] == 2 and wrong[0]["policy"] == "table1-oc-on-2-9-11"
    assert wrong[0]["expected"] == [2, 9, 11] and wrong[0]["expected_kind"] == "open_triangle"
    assert stances[0] == [2, 7, 9] and sorted(wrong[0]["actual"]) == stances[-1] != [2, 9, 11]
    assert "part 2 (table1-oc-on-2-9-11)" in out.reason and "set it on [2, 7, 9] and resume" in out.reason
    assert not [r for r in records if r["kind"] == "command" and r["part"] == 2]


def test_the_host_takes_the_stances_counted_since_its_last_reading():
    """runner/robot.py's reading of STAT gndh= (n, the last stances): only those after the count it
    last saw; none at the first reading (earlier ones are from before the run) or after a reset."""
    from tenslab.runner.robot import DriverRobot
    robot = DriverRobot(driver=None)
    a, b, c = (1, 6, 8), (1, 8, 10), (1, 7, 10)
    assert robot._new_stances((1, (a,))) == ()  # the first reading
    assert robot._new_stances((1, (a,))) == ()  # nothing new (a retried or repeated STAT)
    assert robot._new_stances((3, (a, b, c))) == (b, c)
    assert robot._new_stances((12, (a, b, c))) == (a, b, c)  # 9 new, 3 still listed: the most it can have
    assert robot._new_stances((2, (b, c))) == ()  # a firmware reset: the count starts again
    assert robot._new_stances((3, (b, c, a))) == (a,)
    assert robot._new_stances(None) == ()  # a firmware without a stance history


def test_on_wrong_base_skip_goes_on_from_where_the_robot_rolled_to(tmp_path):
    """Two forward COC steps, faults.on_wrong_base = "skip": the first CO policy rolls on past
    (2,9,11) onto (2,8,11), where the second step's CO policy starts; the first step's OC policy
    is skipped (never commanded) and the run goes on with the second step from there. The second
    CO policy rolls on past (2,4,8) onto (4,8,12), where its OC policy lands: skipped too."""
    url = sim_url(physics="mujoco", watchdog=3)
    steps = 'primitive = "forward"\npolicies = ["table2-mgmc-co", "table1-oc"]\ncount = 2'
    text = experiment_text(url, steps, timeout=6.0).replace("retries = 3", 'retries = 3\non_wrong_base = "skip"')
    exp = load_experiment(write_experiment(tmp_path, text))
    assert [p.name for p in exp.units[1].parts][0] == "table2-mgmc-co-on-2-8-11"
    out = session.start(exp, runs_dir=tmp_path / "runs")
    records = out.run.records()
    wrong = [r for r in records if r["kind"] == "wrong_base"]
    print(f"{out.status}: {[(r['unit'], r['part'], r['expected'], r['actual'], r['action']) for r in wrong]}")
    first = wrong[0]
    assert (first["unit"], first["part"], first["expected"], first["action"]) == ("1.1.1", 2, [2, 9, 11], "skip")
    assert sorted(first["actual"]) == [2, 8, 11]
    assert "step 1.1.2 (table2-mgmc-co-on-2-8-11) starts there: skipped" in first["text"]
    commands = {(r["unit"], r["stage"], r["part"]) for r in records if r["kind"] == "command"}
    assert ("1.1.1", "deformation", 2) not in commands  # the OC policy on the wrong base: never commanded
    assert {("1.1.1", "recovery", 0), ("1.1.2", "deformation", 1)} <= commands  # the next step from (2,8,11)
    assert not [r for r in wrong if (r["unit"], r["part"]) == ("1.1.2", 1)]
    assert "(not commanded)" in out.report
    # the second CO policy rolls on in turn: where its step's OC policy would land (the step's goal),
    # so that one is skipped too and the run completes; anywhere else it would stop
    last = wrong[-1]
    assert (last["unit"], last["part"], last["action"]) == ("1.1.2", 2, "skip"), last
    assert last["text"].endswith("it is where this policy lands: skipped")
    assert out.status == "completed", out.reason
