"""`scene.model = "dynamic"`: an experiment's landing simulated on the MuJoCo plant, as `policy roll` does."""

import json

import pytest
from click.testing import CliRunner
from runner_helpers import write_experiment

from tenslab.cli import main
from tenslab.experiments.loader import load_experiment
from tenslab.experiments.schema import ExperimentFileError
from tenslab.runner import session

# a short roll (1 s ramp, 0.5 s after it) at a friction other than the default: the keys must reach the plant
SCENE = 'model = "dynamic"\nfriction = 0.3\nramp_s = 1.0\nsettle_s = 0.5'


def dynamic_text(scene=SCENE) -> str:
    return f"""\
[experiment]
name = "dyn"
robot = "six-rod"
numbering = "fig8c"
port = "none"

[measure]
source = "manual"
file = "table3"

[scene]
{scene}

[[steps]]
policy = "table2-mgmc-co"
"""


def test_the_dynamic_landing_is_policy_rolls_for_the_same_policy_base_friction_and_ramp(tmp_path):
    exp = load_experiment(write_experiment(tmp_path, dynamic_text()))
    assert exp.scene == "dynamic"
    assert (exp.model.roll.friction, exp.model.roll.ramp_s, exp.model.roll.settle_s) == (0.3, 1.0, 0.5)
    out = session.dry_run(exp)
    prediction = next(r for r in out_records(exp) if r["kind"] == "prediction" and r["stage"] == "deformation")
    ours = prediction["dynamic"]
    cli = CliRunner().invoke(main, ["policy", "roll", "table2-mgmc-co", "--base", "2 7 9", "--friction", "0.3",
                                    "--ramp-s", "1", "--settle-s", "0.5", "--json"])
    assert cli.exit_code == 0, cli.output
    theirs = json.loads(cli.output)
    for key in ("start_base", "bases", "base_kinds", "rest_base", "at_rest", "rolls", "final_contact"):
        assert ours[key] == theirs[key], key
    for key in ("distance_m", "max_tension_N", "sim_seconds"):
        assert ours[key] == pytest.approx(theirs[key], rel=1e-9), key
    # docs/rolling.md (friction 0.3, ramp 1 s): on the plant it rolls on past the quasi-static landing
    assert ours["bases"][:2] == [[2, 7, 9], [2, 9, 11]] and ours["rolls"] >= 1
    assert prediction["landing"]["polygons"] == [[2, 7, 9], [2, 9, 11]]
    # the report prints both landings side by side, the plant's events in place of the rigid tipping
    assert "| quasi-static (rigid tipping) | (2,7,9) -> (2,9,11) | (2,9,11) | 1 |" in out.report
    row = next(line for line in out.report.splitlines() if line.startswith("| dynamic (plant: friction 0.3, ramp 1 s"))
    assert " -> ".join("(" + ",".join(map(str, b)) + ")" for b in ours["bases"]) in row
    assert f"| {ours['distance_m'] * 100:.1f} | {ours['max_tension_N']:.1f} |" in row
    assert "rotation: on the plant: rolls over edge [2, 9]" in out.report
    assert "rotates about edge" not in out.report  # the quasi-static events' text (ground scene)


def out_records(exp):
    """The dry run's journal (a second dry run: the plant is deterministic)."""
    from tenslab.runner.executor import Executor, MemoryJournal
    from tenslab.runner.plan import plan
    journal = MemoryJournal()
    Executor(exp, exp.model.predictor, journal).run(plan(exp))
    return journal.records()


@pytest.mark.parametrize("scene, message", [
    ('model = "dynamics"', "key 'scene.model': 'dynamics' is not one of form-finding, ground, standing, dynamic"),
    ('model = "ground"\nfriction = 0.3',
     "key 'scene.friction': only scene.model = \"dynamic\" takes it (the scene is 'ground')"),
    ('model = "dynamic"\nfriction = -0.1', "key 'scene.friction': -0.1 is outside the physical range 0 .. 10"),
    ('model = "dynamic"\nramp_s = 0', "key 'scene.ramp_s': 0 is outside the physical range 0.01 .. 600 s"),
    ('model = "dynamic"\nrecover_s = -1', "key 'scene.recover_s': -1 is outside the physical range 0.01 .. 600 s"),
])
def test_a_bad_scene_is_one_line_naming_the_key_and_what_is_allowed(tmp_path, scene, message):
    path = write_experiment(tmp_path, dynamic_text(scene))
    with pytest.raises(ExperimentFileError) as err:
        load_experiment(path)
    assert str(err.value) == f"{path}: {message}"
    result = CliRunner().invoke(main, ["run", str(path), "--dry-run"])
    assert result.exit_code == 1 and result.output.strip().count("\n") == 0 and message in result.output


def test_the_shipped_dynamic_experiment_loads():
    exp = load_experiment("forward-roll-dynamic")
    assert exp.scene == "dynamic" and len(exp.units) == 3 and exp.model.roll.ramp_s == 1.0
