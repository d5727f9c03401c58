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
            # every sample has its prediction and command; the actuators are read by the measure
            # phase only (a settle poll reads LEN and STAT: docs/run-folder.md)
            having = [s for s in samples if s[field] is not None and s[field][e] is not None]
            expected = [s[field][e] * scale for s in having]
            wanted = samples if field != "actuator_m" else [s for s in samples if s["phase"] == "measure"]
            assert having == wanted and len(scalars[series]) == len(wanted), series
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


def _views(container):
    for item in getattr(container, "contents", None) or []:
        if hasattr(item, "class_identifier"):
            yield item
        else:
            yield from _views(item)


def test_plots_carry_no_legend_over_them_and_name_their_colours():
    """Issue 22 item 4: the legends covered ~40 % of each plot; the titles say each edge's colour instead."""
    from tenslab.runner.dashboard import PALETTE_NAMES, blueprint, edge_groups
    robot = load_robot("six-rod")
    views = list(_views(blueprint("ground", robot).root_container))
    series = [v for v in views if v.class_identifier == "TimeSeries" and v.origin != "heuristic"]
    assert len(series) == 4 * len(edge_groups(robot))  # lengths, error, tension, actuator
    names = robot.edge_names()
    for view in series:
        assert view.properties["PlotLegend"].visible.as_arrow_array().to_pylist() == [False]
        group = next(g for g in edge_groups(robot) if str(view.name).startswith(g[0] + ":"))
        for i, e in enumerate(group[1]):
            assert f"{names[e]} {PALETTE_NAMES[i]}" in str(view.name)
    # a stage timeline above every grid of time plots, on the one time line
    timelines = [v for v in views if v.class_identifier == "StateTimeline"]
    assert len(timelines) == 5 and all(v.origin == "stage" for v in timelines)


def test_table3_tab_shows_the_deformation_with_bars_named_by_edge_and_stage_marks(tmp_path):
    """The "Table 3 at a glance" tab's entities hold only deformations (the viewer opens at the
    run's end on the last one, not on the recovery); bars are labelled by edge beside the paper's
    5.25 %; the stage in progress is a state on the time line; predicted and measured cables differ."""
    import numpy as np
    from runner_helpers import experiment_text, recording_values, sim_url, write_experiment

    from tenslab.experiments.loader import load_experiment
    from tenslab.runner import session
    from tenslab.runner.dashboard import MEASURED_CABLE_COLOUR

    out = session.start(load_experiment(write_experiment(tmp_path, experiment_text(sim_url(watchdog=30)))),
                        runs_dir=tmp_path / "runs")
    assert out.status == "completed", out.reason
    path, records = out.run.path / "recording.rrd", out.run.records()
    robot = load_robot("six-rod")
    deformations = [r for r in records if r["kind"] == "comparison" and r["stage"] == "deformation"]
    assert deformations and len([r for r in records if r["kind"] == "comparison"]) > len(deformations)
    tables = [v[0] for _, v in recording_values(path, "/table3/deformation/table", "TextDocument:text")]
    assert len(tables) == len(deformations) and all(", deformation" in t.splitlines()[0] for t in tables)
    labels = [v for _, v in recording_values(path, "/table3/deformation/bars/edges", "Boxes2D:labels")]
    assert len(labels) == len(deformations)
    last = deformations[-1]
    assert labels[-1] == [f"{name} {e:.2f} %" for name, e in zip(robot.edge_names(), last["error_percent"])]
    paper = [v for _, v in recording_values(path, "/table3/deformation/bars/paper_max", "LineStrips2D:labels")]
    assert paper and "5.25 %" in paper[-1][0]
    stages = [v[0] for _, v in recording_values(path, "/stage", "StateChange:state")]
    assert stages == [r["stage"] for r in records if r["kind"] == "stage"] + ["end"]
    predicted = [v for _, v in recording_values(path, "/robot/predicted/cables", "LineStrips3D:colors")]
    measured = [v for _, v in recording_values(path, "/robot/measured/cables", "LineStrips3D:colors")]
    assert predicted and measured

    def rgb(packed):
        return np.array([(packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255], dtype=float)
    orange = np.array(MEASURED_CABLE_COLOUR, dtype=float)
    assert all(np.allclose(rgb(c), orange) for colours in measured for c in colours)
    nearest = min(np.linalg.norm(rgb(c) - orange) for colours in predicted for c in colours)
    assert nearest > 150  # no predicted cable is anywhere near the measured orange (red was 95 away)


def test_the_floor_has_a_ruler_and_the_track_its_estimated_distance(tmp_path):
    """On the floor (a robot reporting ground contacts): a 1 m ruler, ticks every 10 cm, and the
    track's distance labelled as the host's estimate (the report's figure)."""
    import numpy as np
    from runner_helpers import recording_values

    robot = load_robot("six-rod")
    board = Dashboard(tmp_path / "recording.rrd", robot, None, "ground", recording_id="t")
    x = robot.geometries["initial"]
    x = np.asarray(x, float) - np.asarray(x, float).min(axis=0)
    for seq, (shift, travelled) in enumerate([(0.0, 0.0), (0.2034, 0.2034)], start=1):
        board.handle({"kind": "stance", "seq": seq, "t": 1000.0 + seq, "unit": "1.1.1", "stage": "deformation",
                      "part": 1, "poll": seq, "nodes": [2, 7, 9], "centre_m": [0.1 + shift, 0.1],
                      "travelled_m": travelled, "positions_m": (x + [shift, 0, 0]).tolist()})
    board.close()
    path = tmp_path / "recording.rrd"
    ruler = recording_values(path, "/robot/floor/scale", "LineStrips3D:strips")
    assert ruler and len(ruler[-1][1]) == 12  # the metre and its 11 ticks
    marks = recording_values(path, "/robot/floor/scale/labels", "Points3D:labels")
    assert marks[-1][1] == ["0", "50 cm", "1 m"]
    distance = recording_values(path, "/robot/track/distance", "Points3D:labels")
    assert distance[-1][1] == ["~20.3 cm travelled (estimate from the ground contacts)"]
