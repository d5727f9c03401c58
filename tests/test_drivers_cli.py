"""`tenslab ports / probe / move / estop / sim serve` against the simulated robot."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)
from click.testing import CliRunner

import tenslab.sim
from tenslab.cli import main

pytestmark = pytest.mark.usefixtures("fresh_sims")


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_ports_lists_and_points_at_the_simulator():
    result = run("ports")
    assert result.exit_code == 0 and "sim://" in result.output
    assert isinstance(json.loads(run("ports", "--json").output)["ports"], list)


def test_probe_shows_handshake_channels_and_status_and_changes_nothing():
    url = sim_url(seed=3)
    result = run("probe", "--port", url)
    assert result.exit_code == 0, result.output
    assert "serial SIM-six-rod-0003" in result.output and "RESET" in result.output
    assert sum(line.split()[0].isdigit() for line in result.output.splitlines()) == 24  # one line a channel
    data = json.loads(run("probe", "--port", url, "--json").output)
    assert len(data["handshake"]["channels"]) == 24 and data["status"]["latches"] == ["RESET"]  # not cleared
    assert data["positions_m"] == pytest.approx([0.30] * 24, abs=1e-4)


def test_move_takes_cm_and_moves_only_the_edges_named():
    url = sim_url(speed=0.5)
    result = run("move", "--port", url, "--ramp-speed", 50, "1-5=25", "2-7=22.5")
    assert result.exit_code == 0, result.output
    sim = tenslab.sim.attach(url)
    d = sim.true_d() - sim.firmware.hidden.d_offset  # what the nominal calibration calls them
    robot = sim.robot
    assert d[robot.parse_edge("1-5")] == pytest.approx(0.25, abs=1e-4)
    assert d[robot.parse_edge("2-7")] == pytest.approx(0.225, abs=1e-4)
    others = np.delete(d, [robot.parse_edge("1-5"), robot.parse_edge("2-7")])
    assert np.allclose(others, 0.30, atol=1e-4)
    assert "25.00" in result.output and "state: READY" in result.output


def test_move_in_another_numbering():
    url = sim_url(speed=0.5)
    result = run("move", "--port", url, "--numbering", "fig5", "--ramp-speed", 50, "0-2=24", "--json")
    assert result.exit_code == 0, result.output
    (edge,) = json.loads(result.output)["edges"].values()
    assert edge["d_m"] == pytest.approx(0.24, abs=1e-4) and edge["length_m"] > 0.3


def test_move_out_of_range_is_refused_before_anything_is_sent():
    url = sim_url()
    result = run("move", "--port", url, "1-5=31")
    assert result.exit_code != 0 and "1-5" in result.output and "[20, 30] cm" in result.output
    assert tenslab.sim.attach(url).firmware.stats.motion_commands == 0


def test_estop_latches_until_cleared():
    url = sim_url(speed=0.5)
    assert run("estop", "--port", url).exit_code == 0
    refused = run("move", "--port", url, "1-5=25")
    assert refused.exit_code != 0 and "ESTOP" in refused.output
    cleared = run("estop", "--port", url, "--clear")
    assert cleared.exit_code == 0 and "READY" in cleared.output
    assert run("move", "--port", url, "--ramp-speed", 50, "1-5=25").exit_code == 0


def test_sim_serve_over_loopback_tcp():
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    server = subprocess.Popen([sys.executable, "-c", "from tenslab.cli import main; main()", "sim", "serve",
                               "--robot", "twelve-rod", "--port", "0", "--seed", "4", "--speed", "50"],
                              stderr=subprocess.PIPE, text=True, env=env)
    try:
        first = server.stderr.readline()
        url = first.split(" on ")[1].split()[0]
        assert url.startswith("socket://127.0.0.1:"), first
        probe = run("probe", "--port", url, "--json")
        assert probe.exit_code == 0, probe.output
        assert json.loads(probe.output)["handshake"]["serial"] == "SIM-twelve-rod-0004"
        moved = run("move", "--port", url, "--ramp-speed", 50, "1-3=10", "--json")
        assert moved.exit_code == 0, moved.output
        (edge,) = json.loads(moved.output)["edges"].values()
        assert edge["d_m"] == pytest.approx(0.10, abs=1e-4) and edge["tension_N"] > 0
    finally:
        server.terminate()
        server.wait(timeout=10)


@pytest.mark.parametrize("args", [[], ["--port", "7777", "--pty"]])
def test_sim_serve_needs_exactly_one_place(args):
    result = run("sim", "serve", "--robot", "six-rod", *args)
    assert result.exit_code != 0 and "--port PORT or --pty" in result.output
