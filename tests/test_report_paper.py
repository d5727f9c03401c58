"""report.md of `tenslab run` reads at a glance (issue 22 item 3): the reference columns are
named as the paper's Table 3, the paper's own error (max 5.25 %, from the shipped data file)
stands beside tenslab's, a simulated robot's "measured" says so, a completed run lists no
step as unfinished, estimates are marked, one 1-based numbering; the text output prints the
springs' energy only."""

import csv
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import tenslab
from tenslab.cli import main
from tenslab.runner.records import Kind
from tenslab.runner.report import build_report, reference_errors

TABLE3 = Path(tenslab.__file__).parent / "experiments" / "data" / "table3-edge-lengths.csv"


def papers_max_error() -> float:
    """Straight from the data file's two columns, |measured - simulated| / simulated x 100."""
    rows = list(csv.DictReader(TABLE3.open()))
    return max(abs(float(r["measured_cm"]) - float(r["simulated_cm"])) / float(r["simulated_cm"]) * 100 for r in rows)


@pytest.fixture(scope="module")
def table3_run(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    experiment = tenslab.load_experiment("table3")
    return tenslab.start_run(experiment, runs_dir=runs)


def test_the_papers_max_error_is_5_25_percent():
    assert round(papers_max_error(), 2) == 5.25


def test_report_names_the_papers_table3_columns_and_its_error(table3_run):
    report = table3_run.report
    assert table3_run.status == "completed"
    head = next(line for line in report.splitlines() if line.startswith("| edge |"))
    assert "paper's Table 3 simulated cm" in head and "paper's Table 3 measured cm" in head
    assert "reference simulated" not in report
    own = re.search(r"The paper's own error \(Table 3[^)]*\): max ([\d.]+), mean ([\d.]+)", report)
    assert own and float(own.group(1)) == pytest.approx(papers_max_error(), abs=0.005)
    tenslabs = re.search(r"tenslab's max ([\d.]+)", report)
    assert tenslabs and report.index(tenslabs.group(0)) < report.index(own.group(0))  # beside tenslab's


def test_report_says_measured_comes_from_the_simulated_robot(table3_run):
    report = table3_run.report
    assert "measured cm (firmware, simulated robot)" in report
    assert "Measured here by tenslab's simulated robot" in report


def test_a_completed_run_lists_no_step_as_not_finished(table3_run):
    manifest, records = table3_run.run.manifest, table3_run.run.records()
    assert "(not finished)" not in table3_run.report
    # even should the journal lack a step's end (an attempt's torn last line), a completed run's plan ran to its end
    without_end = [r for r in records if r["kind"] != Kind.UNIT_DONE]
    assert "(not finished)" not in build_report(manifest, without_end)
    assert "(not finished)" in build_report(manifest | {"status": "interrupted"}, without_end)


def test_reference_errors_are_the_papers_formula():
    ref = {"file": str(TABLE3), "edges": {"1-5": {"simulated_cm": 40.0, "measured_cm": 42.1}, "1-6": {}}}
    np.testing.assert_allclose(reference_errors(ref, ["1-5", "1-6"]), [5.25, np.nan])


def test_text_output_prints_the_springs_energy_only():
    for args in (["relax", "--policy", "table2-mgmc-co"], ["policy", "show", "table2-mgmc-co"]):
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 0, result.output
        energy = [line for line in result.output.splitlines() if "energy" in line]
        assert energy and all("paper_edge" not in line for line in energy), energy
        joules = [float(v) for line in energy for v in re.findall(r"([+-]?\d+\.\d+) J", line)]
        assert joules and max(abs(j) for j in joules) < 100  # 32.1 J and +28.6 J, never the ~1880 J figure


def test_forward_roll_report_is_in_one_1_based_numbering():
    """fig8c throughout (nodes 1..12): the edges, the polygons and the axes the report names."""
    result = CliRunner().invoke(main, ["run", "forward-roll", "--dry-run", "--quiet"])
    assert result.exit_code == 0, result.output
    lists = [[int(n) for n in group.split(",")] for group in re.findall(r"\[(\d+(?:, \d+)+)\]", result.output)]
    edges = [int(n) for a, b in re.findall(r"^\| (\d+)-(\d+) \|", result.output, re.M) for n in (a, b)]
    assert len(lists) > 6 and edges
    nodes = [n for group in lists for n in group] + edges
    assert min(nodes) == 1 and max(nodes) == 12  # 0 would be a 0-based index


def test_the_hosts_distance_is_marked_as_an_estimate(table3_run):
    """Issue 22 item 9: the distance the host follows from the ground contacts is printed as an estimate."""
    stances = [{"kind": Kind.STANCE, "nodes": [2, 7, 9], "travelled_m": 0.0},
               {"kind": Kind.STANCE, "nodes": [2, 9, 11], "travelled_m": 0.2034}]
    report = build_report(table3_run.run.manifest, table3_run.run.records() + stances)
    assert "(2,7,9) -> (2,9,11); 1 rolls." in report
    line = next(line for line in report.splitlines() if "travelled" in line)
    assert line.startswith("Distance travelled: **20.3 cm, an estimate** from rolling kinematics"), line
