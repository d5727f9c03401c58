"""The handshake comes up through the faults the link's soak survives (issue 10, item 8):
1 % of bytes corrupted and 1 % of frames lost in each direction, 100 connections through
real pyserial (in-process sim:// and `sim serve` over TCP)."""

import time

import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)
from click.testing import CliRunner

import tenslab.sim
from tenslab.cli import main
from tenslab.drivers import DriverError, connect
from tenslab.robots import load_robot
from tenslab.sim import SimConfig, SimRobot
from tenslab.sim.server import SimServer

pytestmark = pytest.mark.usefixtures("fresh_sims")
FAULTS = {"corrupt": 0.01, "drop": 0.01}


# A lost frame costs one per-attempt timeout (0.25 s by default) before the retry; the sim
# answers within milliseconds, so 0.1 s still leaves a loaded machine 100x that and makes
# each of the 100 connections quicker (a late reply is a stale id the link already drops)
ATTEMPT_TIMEOUT_S = 0.1


def _soak(url, tries):
    ok, failures, started = 0, [], time.monotonic()
    for _ in range(tries):
        try:
            with connect(url, timeout=ATTEMPT_TIMEOUT_S) as driver:  # HELLO, 24 CHAN, STAT, CLEAR: the CLI's connect
                ok += driver.handshake.n_channels == 24
        except DriverError as exc:
            failures.append(str(exc))
    return ok, failures, time.monotonic() - started


def test_the_handshake_connects_through_one_percent_faults_in_process():
    ok, failures, seconds = _soak(sim_url(**FAULTS), 100)
    print(f"\nsim://, 1 % corrupt + 1 % drop: {ok}/100 connected in {seconds:.1f} s; failures: {failures[:3]}")
    assert ok >= 99


def test_the_handshake_connects_through_one_percent_faults_over_tcp():
    sim = SimRobot(load_robot("six-rod"), SimConfig(**FAULTS))
    with SimServer(sim) as server:
        ok, failures, seconds = _soak(server.url, 100)
    print(f"\nsocket://, 1 % corrupt + 1 % drop: {ok}/100 connected in {seconds:.1f} s; failures: {failures[:3]}")
    assert ok >= 99


def test_the_cli_probes_and_moves_through_the_faults():
    url = sim_url(speed=0.5, **FAULTS)
    # a 24-value reply (~190 bytes) arrives intact 15 % of the time at 1 % per byte: at the
    # handshake's 25 attempts one 24-value read in 60 fails (0.85^25; CI met it in probe's
    # POS), at 61 one in 20000 (0.85^61). A move reads STAT and POS several times.
    probe = CliRunner().invoke(main, ["probe", "--port", url, "--retries", "60"])
    assert probe.exit_code == 0, probe.output
    moves = [CliRunner().invoke(main, ["move", "--port", url, "--retries", "60", "--ramp-speed", "50", "1-5=25"])
             for _ in range(3)]
    assert [m.exit_code for m in moves].count(0) >= 2, [m.output for m in moves]
    sim = tenslab.sim.attach(url)
    assert sim.firmware.stats.bad_frames > 0  # the faults were there
