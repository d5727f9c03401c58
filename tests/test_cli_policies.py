"""`tenslab policy ...` and `tenslab search ...` through the real click entry point."""

import json

import pytest
from click.testing import CliRunner

from tenslab.cli import main


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def as_json(*args):
    result = invoke(*args, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


REQUIRED = {"robot", "numbering", "policy", "edges", "energy_J", "actuation_energy_J", "solver",
            "heuristic", "landing", "actuated_edges"}


@pytest.mark.parametrize("name", ["table1-co", "table1-oc", "table1-oo", "table1-pd", "table1-dp",
                                  "table2-mgmc-co", "table4-mgmc-pd", "table4-mgmc-dp"])
def test_policy_show_json_shape(name):
    out = as_json("policy", "show", name)
    assert REQUIRED <= set(out)
    h = out["heuristic"]
    assert set(h) >= {"value_m", "base", "axis", "gcom_m"} and h["gcom_m"][1] == pytest.approx(h["value_m"])
    assert set(out["energy_J"]) == {"springs", "paper_edge"}
    assert all(isinstance(p, list) for p in out["landing"]) and sorted(out["landing"][0]) == sorted(h["base"])
    assert out["solver"]["converged"]


def test_numbering_of_the_output():
    fig5 = as_json("policy", "show", "table1-oc")
    fig8c = as_json("policy", "show", "table1-oc", "--numbering", "fig8c")
    assert fig5["numbering"] == "fig5" and sorted(fig5["landing"][-1]) == [0, 8, 9]
    assert sorted(fig8c["landing"][-1]) == [1, 6, 11]  # fig5 (0, 8, 9) in fig8c
    assert set(fig5["actuated_edges"]) == {"6-9", "8-10"} and len(fig8c["actuated_edges"]) == 2
    assert fig5["heuristic"]["value_m"] == fig8c["heuristic"]["value_m"]


def test_search_greedy_json(tmp_path):
    out = as_json("search", "greedy", "--robot", "six-rod", "--step", "OC", "--base", "8 9 11", "--numbering", "fig5",
                  "--out", tmp_path / "oc")
    assert out["evaluations"] == 48 and out["search"]["evaluations_one_by_one"] == 33
    assert set(out["actuated_edges"]) == {"6-9", "8-10"} and out["actuated_edges"]["6-9"] == 0.2
    assert out["heuristic"]["value_m"] < 0
    check = invoke("policy", "check", tmp_path / "oc.toml")
    assert check.exit_code == 0 and check.output.strip().endswith("ok")


def test_search_mgmc_writes_policy_csv_and_plot(tmp_path):
    out = as_json("search", "mgmc", "--robot", "twelve-rod", "--step", "PD", "--generations", 3, "--samples", 20,
                  "--delta-cm", 1, "--seed", 1, "--out", tmp_path / "m")
    assert out["evaluations"] == 60 and len(out["search"]["per_generation"]) == 3
    for path in out["output"].values():
        assert (tmp_path / path.split("/")[-1]).exists()
    again = as_json("policy", "show", tmp_path / "m.toml")
    assert again["heuristic"]["value_m"] == pytest.approx(out["heuristic"]["value_m"], abs=1e-12)


def test_search_mgmc_writes_into_searches_by_default(tmp_path, monkeypatch):
    """Without --out the three files go to searches/, not loose into the working folder."""
    monkeypatch.chdir(tmp_path)
    out = as_json("search", "mgmc", "--robot", "six-rod", "--step", "CO", "--generations", 1, "--samples", 4)
    assert out["output"] == {kind: f"searches/mgmc-co-seed1.{ext}"
                             for kind, ext in (("policy", "toml"), ("csv", "csv"), ("plot", "png"))}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["searches"]
    assert sorted(p.name for p in (tmp_path / "searches").iterdir()) == [
        "mgmc-co-seed1.csv", "mgmc-co-seed1.png", "mgmc-co-seed1.toml"]


@pytest.mark.parametrize("robot, step, given, paper", [
    ("six-rod", "CO", ("--generations", 1), {"generations": 1, "samples": 500}),    # paper: 30 x 500
    ("twelve-rod", "PD", ("--samples", 2), {"generations": 25, "samples": 2}),     # paper: 25 x 100
])
def test_search_mgmc_defaults_to_the_papers_settings(tmp_path, robot, step, given, paper):
    """Without --generations/--samples MGMC runs with the paper's (docs/paper.md "Multi-generation Monte Carlo")."""
    out = as_json("search", "mgmc", "--robot", robot, "--step", step, *given, "--out", tmp_path / "m")
    assert {k: out["search"][k] for k in paper} == paper
    assert out["evaluations"] == paper["generations"] * paper["samples"]


def test_policy_map_and_back(tmp_path):
    first = invoke("policy", "map", "table2-mgmc-co", "--base", "1 5 9", "--axis", "1 5", "-o", tmp_path / "m.toml")
    assert first.exit_code == 0, first.output
    out = as_json("policy", "map", tmp_path / "m.toml", "--base", "2 7 9", "--axis", "2 9")
    paper = as_json("policy", "show", "table2-mgmc-co")
    assert out["actuated_edges"] == paper["actuated_edges"]
    assert out["heuristic"]["value_m"] == pytest.approx(paper["heuristic"]["value_m"], abs=1e-9)


def test_policy_predict_and_primitive():
    out = as_json("policy", "predict", "table1-oc")
    assert out["step_sequence"] == "OC" and out["at_rest"]
    prim = as_json("policy", "primitive", "table4-mgmc-pd", "left", "--then", "table4-mgmc-dp", "--steps", 2)
    assert prim["complete"] and [r["direction"] for r in prim["steps"]] == ["given", "given", "left", "left"]


@pytest.mark.parametrize("args, message", [
    (("search", "greedy", "--robot", "six-rod", "--step", "XY"), "unknown step type"),
    (("search", "greedy", "--robot", "six-rod", "--step", "CO", "--base", "8 9 11", "--numbering", "fig5"),
     "is an open_triangle"),
    (("search", "greedy", "--robot", "six-rod", "--step", "CO", "--base", "0 8 99", "--numbering", "fig5"), "no node 99"),
    (("search", "greedy", "--robot", "six-rod", "--step", "CO", "--base", "0 8 9", "--axis", "0 3",
      "--numbering", "fig5"), "not a side"),
    (("search", "mgmc", "--robot", "six-rod", "--step", "CO", "--generations", 1, "--samples", 1,
      "--delta-cm", 0), "--delta-cm 0.0 is outside the physical range 0.001 .. 100 cm"),
    (("search", "greedy", "--robot", "six-rod", "--step", "CO", "--neutral-cm", 40), "outside the range"),
    (("policy", "show", "no-such-policy"), "unknown policy"),
    (("policy", "map", "table2-mgmc-co", "--base", "1 3 5", "--axis", "1 3"), "onto an open_triangle"),
])
def test_bad_input_is_one_clear_line(args, message):
    result = invoke(*args)
    assert result.exit_code != 0
    assert message in result.output and "Traceback" not in result.output


def test_check_fails_on_a_policy_that_does_not_tip():
    result = invoke("policy", "check", "table1-co")
    assert result.exit_code == 1 and "no step" in result.output


def test_bad_file_is_one_clear_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[policy]\nrobot = "six-rod"\n[actuation]\nlengths_m = {"1-5" = 0.5}\n')
    result = invoke("policy", "check", path)
    assert result.exit_code != 0 and "outside the robot's range" in result.output


@pytest.mark.parametrize("axis", ["2 9", "9 2"])
def test_policy_map_keeps_the_axis_as_asked(axis):
    """An axis is an edge: `--axis "9 2"` is reported as [9, 2] even where the symmetry found maps the
    policy's own axis onto it reversed."""
    result = CliRunner().invoke(main, ["policy", "map", "table2-mgmc-co", "--base", "2 7 9", "--axis", axis])
    assert result.exit_code == 0, result.output
    asked = [int(v) for v in axis.split()]
    assert f"axis {asked}" in result.output.splitlines()[1]
    shown = json.loads(CliRunner().invoke(main, ["policy", "map", "table2-mgmc-co", "--base", "2 7 9", "--axis", axis,
                                                 "--json"]).output)
    assert shown["heuristic"]["axis"] == asked
