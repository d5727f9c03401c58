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
