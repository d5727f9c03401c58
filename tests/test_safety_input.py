"""Issue 18 items 5, 9-11: bad input is refused in one line naming the value (and what is
allowed), before anything is sent to a robot; nothing is accepted silently.

Every test goes through the CLI (click's CliRunner) or the loaders a command calls, against
the simulated robot over real pyserial."""

import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)
from click.testing import CliRunner

import tenslab.sim
from tenslab.cli import main

pytestmark = pytest.mark.usefixtures("fresh_sims")
LONG = "x" * 5000  # "File name too long" for the OS


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def one_line_error(result, *words):
    """The command failed with exactly one line, `Error: ...`, holding every word."""
    lines = result.output.strip().splitlines()
    assert result.exit_code == 1, result.output
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


# -- item 9: one-line errors naming the value ------------------------------------------------------
@pytest.mark.parametrize("speed, shown", [("0", "0"), ("1e-9", "1e-09"), ("-3", "-3"), ("inf", "inf")])
def test_move_ramp_speed_out_of_range_is_refused_before_connecting(speed, shown):
    url = sim_url()
    line = one_line_error(run("move", "--port", url, "--ramp-speed", speed, "1-5=25"),
                          f"--ramp-speed {shown} is outside the physical range 0.01 .. 100 cm/s")
    assert "connecting" not in line
    assert url not in tenslab.sim.registry._SIMS  # the port was never opened: no robot was made


@pytest.mark.parametrize("url, words", [
    ("socket://127.0.0.1:99999", ("'99999' is not a TCP port (0 .. 65535)",)),
    ("sim://six-rod?seed=-1", ("sim option seed=-1 is outside the physical range 0 .. 4294967295",)),
    ("sim://six-rod?timescale=1e-6", ("sim option timescale=1e-06 is outside the physical range 0.01 .. 1000",)),
    ("sim://six-rod?speed=1e-300", ("sim option speed=1e-300 is outside the physical range 0.0001 .. 1 m/s",)),
])
def test_a_port_url_out_of_range_is_one_line(url, words):
    one_line_error(run("probe", "--port", url), *words)


@pytest.mark.parametrize("args", [("relax", "--robot", LONG), ("run", LONG, "--dry-run"),
                                  ("policy", "show", LONG)])
def test_a_name_thousands_of_characters_long_is_unknown_in_one_line(args):
    line = one_line_error(run(*args), "unknown", "x" * 50 + "...", "and no such file")
    assert len(line) < 400  # the name is cut, not printed whole


def test_a_latched_robot_is_refused_before_move_says_it_is_moving():
    url = sim_url(speed=0.5)
    assert run("estop", "--port", url).exit_code == 0
    result = run("move", "--port", url, "1-5=25")
    assert result.exit_code == 1
    assert "moving" not in result.output
    assert f"Error: the robot on {url} is latched (ESTOP" in result.output and "nothing was moved" in result.output
    assert f"tenslab estop --port {url} --clear" in result.output  # a person's decision, said how
    assert tenslab.sim.attach(url).firmware.stats.motion_commands == 0
