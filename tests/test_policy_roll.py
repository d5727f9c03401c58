"""`tenslab policy roll` and `tenslab relax --physics mujoco`: the plant from the command line."""

import json

import pytest
from click.testing import CliRunner

from tenslab.cli import main


def run(*args):
    return CliRunner().invoke(main, list(args))


def test_roll_of_table2_rolls_twice_as_measured_outside_the_code():
    """PLANT.md (a MuJoCo model built outside tenslab, friction 0.8, 5 s ramp): the lowest
    nodes go (2,7,9) -> (2,9,11) -> (2,8,11): it rolls on past the quasi-static landing."""
    result = run("policy", "roll", "table2-mgmc-co", "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    assert {"start_base", "bases", "rest_base", "rolls", "distance_m", "sim_seconds", "wall_seconds",
            "max_tension_N"} <= set(out)
    assert out["start_base"] == [2, 7, 9] and out["quasi_static_landing"] == [[2, 7, 9], [2, 9, 11]]
    assert [sorted(b) for b in out["bases"]] == [[2, 7, 9], [2, 9, 11], [2, 8, 11]]
    assert sorted(out["rest_base"]) == [2, 8, 11] and out["at_rest"] and out["rolls"] == 2
    assert out["sim_seconds"] == pytest.approx(0.5 + 5 + 4, abs=0.02)
    # two rolls over triangles of ~0.4 m sides move the centre of mass some decimetres
    assert 0.1 < out["distance_m"] < 0.5
    # every tension at least the neutral pretension, below what a 20 cm actuator on a 1193 N/m cord gives
    assert 20.0 < out["max_tension_N"] < 150.0


def test_a_recovery_stage_at_tipping_lands_table2_where_its_file_says():
    """Back to the neutral over 1 s as soon as it tips: no momentum carries it past (2,9,11)."""
    out = json.loads(run("policy", "roll", "table2-mgmc-co", "--recover-s", "1", "--json").output)
    assert [sorted(b) for b in out["bases"]] == [[2, 7, 9], [2, 9, 11]]
    assert sorted(out["rest_base"]) == sorted(out["expected_landing"]) == [2, 9, 11] and out["at_rest"]


def test_roll_output_is_in_the_asked_numbering():
    result = run("policy", "roll", "table2-mgmc-co", "--ramp-s", "1", "--settle-s", "0.5", "--numbering", "fig5",
                 "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    assert sorted(out["start_base"]) == [3, 5, 6]  # fig8c (2, 7, 9) in Table 1's labels (map in six-rod.toml)


@pytest.mark.parametrize("args, message", [
    (("policy", "roll", "table2-mgmc-co", "--friction", "-0.5"), "--friction -0.5 is outside the physical range 0 .. 10"),
    (("policy", "roll", "table2-mgmc-co", "--ramp-s", "0"), "--ramp-s 0.0 is outside the physical range 0.01 .. 600 s"),
    (("policy", "roll", "table2-mgmc-co", "--ramp-s", "-2"), "--ramp-s -2.0 is outside the physical range 0.01 .. 600 s"),
    (("policy", "roll", "table2-mgmc-co", "--recover-s", "0"), "--recover-s 0.0 is outside the physical range 0.01 .. 600 s"),
    (("policy", "roll", "table2-mgmc-co", "--base", "1 5"),
     "--base: '1 5' is not one of six-rod's polygons (closed_triangle, open_triangle; tenslab policy show lists a policy's)"),
    (("policy", "roll", "table2-mgmc-co", "--ramp-s", "1e9"), "--ramp-s 1000000000.0 is outside the physical range 0.01 .. 600 s"),
    (("relax", "--policy", "table2-mgmc-co", "--physics", "bogus"), "--physics 'bogus' is not one of relax, mujoco"),
])
def test_bad_input_is_one_line_naming_the_value(args, message):
    result = run(*args)
    assert result.exit_code == 1
    assert result.output.strip() == f"Error: {message}"


def test_relax_on_the_plant_gives_relax_json_and_the_solvers_lengths():
    solver = json.loads(run("relax", "--policy", "table2-mgmc-co", "--accuracy", "precise", "--json").output)
    result = run("relax", "--policy", "table2-mgmc-co", "--physics", "mujoco", "--json")
    assert result.exit_code == 0, result.output
    plant = json.loads(result.output)
    assert set(plant) == set(solver) and set(plant["solver"]) == set(solver["solver"])
    assert plant["solver"]["converged"] and plant["solver"]["residual_N"] < 1e-6
    gap = max(abs(plant["edges"][e]["length_m"] - solver["edges"][e]["length_m"]) for e in solver["edges"])
    assert gap < 1e-6
