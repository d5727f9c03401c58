"""The rerun recording of a run (runner/dashboard.py), read back with rerun's own reader."""

from __future__ import annotations

import pytest

from tenslab.robots import load_robot
from tenslab.runner.dashboard import Dashboard, no_display


def test_spawn_without_a_display_says_so_at_once(tmp_path, monkeypatch, capsys):
    """Issue 10 item 17: no viewer is tried (no ~22 s of rerun ERROR logs) where no window can open."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    robot = load_robot("six-rod")
    board = Dashboard(tmp_path / "recording.rrd", robot, None, "form-finding", recording_id="t", spawn=True)
    board.close()
    err = capsys.readouterr().err
    assert not board.spawned
    assert err.count("\n") == 1 and "cannot start a rerun viewer: no display" in err
    assert "ERROR" not in err and (tmp_path / "recording.rrd").stat().st_size > 0  # the file is still written


@pytest.mark.parametrize("env, expected", [({}, "no display"), ({"DISPLAY": ":99"}, None),
                                           ({"WAYLAND_DISPLAY": "wayland-0"}, None)])
def test_no_display_reads_the_environment(env, expected):
    import sys
    if sys.platform.startswith(("darwin", "win")):
        pytest.skip("a desktop OS always has a display")
    got = no_display(env)
    assert (got is None) if expected is None else (expected in got)


def test_edge_groups_are_the_robots_polygons_and_cover_every_edge_once():
    from tenslab.runner.dashboard import GROUP_SIZE, edge_groups
    for name in ("six-rod", "twelve-rod"):
        robot = load_robot(name)
        groups = edge_groups(robot)
        members = [e for _, group in groups for e in group]
        assert sorted(members) == list(range(robot.n_edges))  # every edge in exactly one group
        assert max(len(g) for _, g in groups) <= GROUP_SIZE  # at most 8 series (predicted + measured) a plot
    six = load_robot("six-rod")
    triangles = {frozenset(frozenset(six.edges[e]) for e in group) for _, group in edge_groups(six)}
    expected = {frozenset(frozenset((t[i], t[(i + 1) % 3])) for i in range(3)) for t in six.polygons["closed_triangle"]}
    assert triangles == expected  # the six-rod's 24 cables are its 8 closed triangles


def test_recording_holds_tensions_actuators_colours_and_table3(tmp_path):
    """Issue 10 item 18, read back from the .rrd with rerun's reader: tensions and commanded vs actual
    actuator lengths per sample, one colour per edge (line predicted, points measured), and a
    per-stage Table 3 (markdown table and error bars) equal to the journal's comparison."""
    import numpy as np
    from runner_helpers import experiment_text, recording_scalars, recording_values, sim_url, write_experiment

    from tenslab.experiments.loader import load_experiment
    from tenslab.runner import session
    from tenslab.runner.dashboard import edge_groups

    # watchdog 30 s: a loaded 2-core machine once stalled the in-process sim past the default 1 s
    out = session.start(load_experiment(write_experiment(tmp_path, experiment_text(sim_url(watchdog=30)))),
                        runs_dir=tmp_path / "runs")
    assert out.status == "completed", out.reason
    path = out.run.path / "recording.rrd"
    records = out.run.records()
    samples = [r for r in records if r["kind"] == "sample"]
    robot = load_robot("six-rod")
    scalars = recording_scalars(path)
    for e, name in enumerate(robot.edge_names()):
        for series, field, scale in ((f"/tension/{name}/predicted", "predicted_tension_N", 1.0),
                                     (f"/actuator/{name}/commanded", "commanded_m", 100.0),
                                     (f"/actuator/{name}/actual", "actuator_m", 100.0)):
            expected = [s[field][e] * scale for s in samples if s[field][e] is not None]
            assert len(expected) == len(samples) and len(scalars[series]) == len(samples), series
            np.testing.assert_allclose(scalars[series][:, 1], expected, rtol=1e-6)
        assert f"/tension/{name}/measured" not in scalars  # the linear-actuator six-rod does not sense tension

    from rerun.chunk import RrdReader
    static = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        for column in ("SeriesLines:colors", "SeriesPoints:colors"):
            if column in batch.schema.names:
                static[(chunk.entity_path, column)] = batch.column(column).to_pylist()[0][0]
    for _, group in edge_groups(robot):
        colours = []
        for e in group:
            name = robot.edge_name(e)
            line = static[(f"/lengths/{name}/predicted", "SeriesLines:colors")]
            assert static[(f"/lengths/{name}/measured", "SeriesPoints:colors")] == line  # one colour per edge
            assert static[(f"/actuator/{name}/actual", "SeriesPoints:colors")] == line
            colours.append(line)
        assert len(set(colours)) == len(colours)  # told apart within a plot

    comparisons = [r for r in records if r["kind"] == "comparison"]
    bars = [v for _, v in recording_values(path, "/table3/error_percent", "BarChart:values")]
    tables = [v for _, v in recording_values(path, "/table3/table", "TextDocument:text")]
    assert len(bars) == len(tables) == len(comparisons) >= 3  # rest, deformation, recovery
    for c, bar, table in zip(comparisons, bars, tables):
        text = table[0]
        assert text.startswith(f"## Step {c['unit']}, {c['stage']}")
        assert bar[0]["shape"] == [robot.n_edges]  # a tensor: one bar per edge, in the table's order
        np.testing.assert_allclose(bar[0]["buffer"], c["error_percent"], rtol=1e-12)
        for e, name in enumerate(robot.edge_names()):  # the report's row: predicted, measured, error
            row = next(line for line in text.splitlines() if line.startswith(f"| {name} |"))
            cells = [x.strip() for x in row.strip("|").split("|")]
            assert float(cells[2]) == round(c["predicted_m"][e] * 100, 2)
            assert float(cells[3]) == round(c["measured_m"][e] * 100, 2)
            assert float(cells[4]) == round(c["error_percent"][e], 2)
