"""`tenslab relax`: the table, the stable JSON shape, the Table 3 comparison, bad input."""

import json

import pytest
from click.testing import CliRunner
from conftest import paper_path

from tenslab.cli import main


def run(*args):
    return CliRunner().invoke(main, list(args))


def test_json_shape_is_stable():
    result = run("relax", "--robot", "six-rod", "--policy", "table2-mgmc-co", "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    assert out["robot"] == "six-rod" and out["numbering"] == "fig8c"
    edge = out["edges"]["1-5"]
    assert set(edge) >= {"d_m", "length_m", "spring_length_m", "tension_N", "slack"}
    assert edge["d_m"] == pytest.approx(0.291)
    assert edge["length_m"] == pytest.approx(0.431, abs=0.001)  # Table 3: 43.1 cm
    assert edge["spring_length_m"] == pytest.approx((edge["length_m"] - 0.291) / 2)
    assert set(out["energy_J"]) == set(out["actuation_energy_J"]) == {"springs", "paper_edge"}
    solver = out["solver"]
    assert solver["converged"] is True and solver["residual_N"] < 1e-6 and solver["rod_error_m"] < 1e-9
    assert {"message", "iterations", "seconds"} <= set(solver)


def test_compare_adds_table3_columns_with_paper_error_convention():
    result = run("relax", "--policy", "table2-mgmc-co", "--compare", str(paper_path("table3_edge_lengths.csv")), "--json")
    assert result.exit_code == 0, result.output
    edge = json.loads(result.output)["edges"]["3-6"]
    assert edge["measured_m"] == pytest.approx(0.401)
    assert edge["paper_simulated_m"] == pytest.approx(0.381)
    assert edge["error_percent"] == pytest.approx(abs(0.401 - edge["length_m"]) / edge["length_m"] * 100)
    table = run("relax", "--policy", "table2-mgmc-co", "--compare", "table3")
    assert table.exit_code == 0 and "error %" in table.output and "measured cm" in table.output


def test_lengths_in_cm_and_numbering():
    result = run("relax", "--robot", "six-rod", "--numbering", "fig5", "--lengths", "0-9=20", "5-6=20", "--json")
    assert result.exit_code == 0, result.output
    edges = json.loads(result.output)["edges"]
    assert edges["0-9"]["d_m"] == pytest.approx(0.20) and edges["5-6"]["d_m"] == pytest.approx(0.20)
    assert edges["0-2"]["d_m"] == pytest.approx(0.30)


@pytest.mark.parametrize("args, message", [
    (["--robot", "six-rod", "1-3=25"], "edge '1-3' (fig8c) is not a cable"),
    (["--robot", "six-rod", "1-5=35"], "35.0 cm is outside the range of edge 1-5 [20, 30] cm"),
    (["--robot", "six-rod", "1-5"], "'1-5' is not EDGE=CM"),
    (["--robot", "six-rod", "1-5=abc"], "'abc' is not a number of cm"),
    (["--robot", "octopus"], "unknown robot 'octopus'"),
    (["--policy", "missing.toml"], "unknown policy 'missing.toml'"),
    (["--robot", "six-rod", "--compare", "nope.csv"], "--compare nope.csv: cannot read"),
    ([], "give --robot"),
])
def test_bad_input_is_one_line_and_non_zero(args, message):
    result = run("relax", *args)
    assert result.exit_code != 0
    assert message in result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1


def test_malformed_policy_file(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('[policy]\nrobot = "six-rod"\n[actuation]\nlengths_m = { "1-5" = 0.9 }\n')
    result = run("relax", "--policy", str(path))
    assert result.exit_code != 0 and "outside the robot's range" in result.output and str(path) in result.output
    path.write_text("[policy\n")
    result = run("relax", "--policy", str(path))
    assert result.exit_code != 0 and "not valid TOML" in result.output
