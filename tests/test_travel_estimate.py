"""Distance a lab can trust (issue 21 item 4): the host's travel estimate from rolling kinematics
(ground contacts per stance; rolls about the shared nodes; a change of shape keeps the centre of
mass over the same floor point) against the MuJoCo plant's true travel, on forward-roll."""

import numpy as np

from tenslab.experiments.loader import load_experiment
from tenslab.runner import session
from tenslab.runner.report import captured_travel
from tenslab.runner.robot import sim_start_url


def test_forward_roll_on_the_plant_travels_what_the_plant_says_within_ten_percent(tmp_path):
    import tenslab.sim
    # watchdog 3 s (test_runner_plant.py: a loaded machine's heartbeat can be late by more than 1 s)
    port = "sim://six-rod?seed=1&speed=0.1&physics=mujoco&watchdog=3&name=travel-test"
    exp = load_experiment("forward-roll", port=port)
    out = session.start(exp, runs_dir=tmp_path / "runs")
    assert out.status == "completed", out.reason
    plant = tenslab.sim.attach(sim_start_url(exp)).firmware.twin
    true = float(np.linalg.norm((plant.plant.centre_of_mass - plant.start_centre)[:2]))
    stances = [r for r in out.run.records() if r["kind"] == "stance"]
    estimate = stances[-1]["travelled_m"]
    print(f"forward-roll on the plant: estimate {estimate * 100:.1f} cm, plant {true * 100:.1f} cm "
          f"({(estimate / true - 1) * 100:+.1f} %), {len(stances) - 1} rolls")
    assert len(stances) >= 5  # three COC steps: two rolls each (the OC parts skipped: it rolled past)
    assert abs(estimate / true - 1) < 0.10
    assert f"Distance travelled: **{estimate * 100:.1f} cm, an estimate** from rolling kinematics" in out.report
    tenslab.sim.discard(sim_start_url(exp))


def test_motion_capture_wins_over_the_estimate_in_the_report():
    records = [{"kind": "sample", "positions_m": [[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]]},
               {"kind": "sample", "positions_m": None},
               {"kind": "sample", "positions_m": [[0.3, 0.4, 0.0], [0.5, 0.4, 0.0]]}]
    assert abs(captured_travel(records) - 0.5) < 1e-12
    assert captured_travel(records[:2]) is None


def test_the_report_says_the_distance_is_an_estimate_and_how_it_was_made(tmp_path):
    from tenslab.runner.report import _stances
    lines = _stances([{"kind": "stance", "nodes": [2, 7, 9], "travelled_m": 0.0},
                      {"kind": "stance", "nodes": [2, 9, 11], "travelled_m": 0.123}])
    text = "\n".join(lines)
    assert "12.3 cm, an estimate** from rolling kinematics" in text and "runner/track.py" in text
    assert "motion capture" not in text
