"""The simulated robot on a shared line (`sim serve` over TCP) and the firmware's limits:
observers, departed clients, BYE and the watchdog, error replies, typing by hand.
Everything through real pyserial."""

import time

import numpy as np
import pytest
import serial
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)
from click.testing import CliRunner

from tenslab.cli import main
from tenslab.drivers import FirmwareError, Link, protocol
from tenslab.drivers.codec import Decoder, encode
from tenslab.robots import load_robot
from tenslab.sim import SimConfig, SimRobot
from tenslab.sim.server import SimServer

pytestmark = pytest.mark.usefixtures("fresh_sims")


@pytest.fixture
def served():
    sim = SimRobot(load_robot("six-rod"), SimConfig(speed=0.5, watchdog=1.0))
    with SimServer(sim) as server:
        yield sim, server


def raw(url, timeout=0.5):
    return serial.serial_for_url(url, timeout=timeout)


def exchange(port, frame_id, verb, *args, wait=1.0):
    """Send one frame on a raw pyserial port; the reply with that id."""
    port.write(encode(frame_id, verb, *args))
    decoder, deadline = Decoder(), time.monotonic() + wait
    while time.monotonic() < deadline:
        for item in decoder.feed(port.read(512)):
            if getattr(item, "id", None) == frame_id:
                return item
    raise AssertionError(f"no reply to {verb}")


def test_a_second_client_may_read_and_estop_but_not_move(served):
    sim, server = served
    with Link.open(server.url, heartbeat=False) as owner:
        owner.request("CLEAR")
        with raw(server.url) as other:
            assert exchange(other, 1, "STAT").verb == "OK"
            busy = exchange(other, 2, "SET", 0, 205000)
            assert busy.verb == "ER" and int(busy.args[0]) == protocol.Err.BUSY
            assert exchange(other, 3, "CLEAR").args[1] == "BUSY"
            assert exchange(other, 4, "ESTOP").verb == "OK"
        with pytest.raises(FirmwareError, match="ESTOP"):
            owner.request("SET", 0, 250000)
    assert sim.firmware.stats.motion_commands == 0


def test_a_departed_clients_frame_never_acts(served):
    sim, server = served
    before = sim.true_d()
    with Link.open(server.url, heartbeat=False) as owner:
        owner.request("CLEAR")
        late = raw(server.url)
        late.write(encode(7, "SET", 0, 205000))  # sent while A owns motion; B never reads, and goes
        late.close()
        time.sleep(0.2)
    time.sleep(0.2)  # A gone too: in the issue, this is when the queued SET ran
    with Link.open(server.url, heartbeat=False) as third:
        third.request("STAT")
    np.testing.assert_array_equal(sim.true_d(), before)
    assert sim.firmware.stats.motion_commands == 0


def test_an_observers_frames_do_not_feed_the_owners_watchdog(served):
    sim, server = served
    with Link.open(server.url, heartbeat=False) as owner:
        owner.request("PING")
        with Link.open(server.url, heartbeat=0.05):  # an observer pinging all along
            time.sleep(1.3)
        assert "WDOG" in owner.request("STAT").fields["latch"]


def latches(url) -> str:
    with raw(url) as port:
        return protocol.split_fields(exchange(port, 1, "STAT").args)[1]["latch"]


def test_a_clean_close_says_bye_and_leaves_no_watchdog_latch(served):
    sim, server = served
    with Link.open(server.url) as link:
        link.request("CLEAR")
    time.sleep(1.3)  # longer than the watchdog
    assert latches(server.url) == "-"
    # a host that vanishes (no BYE) still trips it
    port = raw(server.url)
    exchange(port, 1, "PING")
    port.close()
    time.sleep(1.3)
    assert "WDOG" in latches(server.url)


def test_two_moves_in_a_row_succeed(served):
    sim, server = served
    for cm in (25, 24):
        result = CliRunner().invoke(main, ["move", "--port", server.url, "--ramp-speed", "50", f"1-5={cm}"])
        assert result.exit_code == 0, result.output
        time.sleep(1.3)  # the watchdog's time between two commands of a lab day
    edge = sim.robot.parse_edge("1-5")
    assert sim.true_d()[edge] - sim.firmware.hidden.d_offset[edge] == pytest.approx(0.24, abs=1e-4)


@pytest.mark.parametrize("verb", ["PING", "BYE"])  # ESTOP with extra words stops: below
def test_ping_estop_and_bye_take_no_arguments(verb):
    with raw(sim_url()) as port:
        reply = exchange(port, 1, verb, "now")
    assert reply.verb == "ER" and int(reply.args[0]) == protocol.Err.SYNTAX


def test_a_line_longer_than_the_wire_buffer_is_counted_and_rejected():
    url = sim_url()
    with raw(url) as port:
        port.write(b"$1 STAT " + b"x" * 3000)  # never ends
        port.write(b"\n")
        stat = exchange(port, 2, "STAT")
    assert int(protocol.split_fields(stat.args)[1]["bad"]) >= 1


def test_a_flood_of_junk_gets_a_trickle_of_error_replies():
    url = sim_url()
    flood = b"$" * 200_000
    with raw(url, timeout=0.2) as port:
        port.write(flood)
        port.write(b"\n")
        time.sleep(0.3)
        replies = port.read(10_000_000)
        stat = exchange(port, 1, "STAT")
    bad = int(protocol.split_fields(stat.args)[1]["bad"])
    print(f"\n{len(flood)} bytes of '$' -> {len(replies)} bytes of replies ({bad} frames rejected, all counted)")
    assert bad >= 199_000 and len(replies) < len(flood) / 100


def test_a_handler_that_fails_answers_internal_and_the_server_keeps_serving(served):
    sim, server = served

    def broken(args, t):
        raise ZeroDivisionError("a firmware bug")

    sim.firmware._handlers["LEN"] = broken
    with Link.open(server.url, heartbeat=False) as link:
        with pytest.raises(FirmwareError, match="error 10 INTERNAL"):
            link.request("LEN")
        assert link.request("STAT").fields["st"] == "RESET"
    assert sim.firmware.stats.internal_errors == 1


def test_lenient_mode_takes_a_line_as_a_person_edits_it():
    url = sim_url(lenient=1)
    with raw(url) as port:
        port.write(b"$1 ESTPP\x7f\x7fOP\r\n")  # a typo, two backspaces, the rest
        time.sleep(0.2)
        stat = exchange(port, 2, "STAT")
    assert "ESTOP" in protocol.split_fields(stat.args)[1]["latch"]


def test_a_restarted_sim_serve_keeps_counting_boots(tmp_path):
    import os
    import subprocess
    import sys
    env = {**os.environ, "TENSLAB_STATE_DIR": str(tmp_path)}
    boots = []
    for _ in range(2):
        server = subprocess.Popen([sys.executable, "-m", "tenslab.cli", "sim", "serve", "--robot", "six-rod",
                                   "--port", "0"], stderr=subprocess.PIPE, text=True, env=env)
        try:
            url = server.stderr.readline().split(" on ")[1].split()[0]
            with Link.open(url, heartbeat=False) as link:
                boots.append(int(link.hello["boot"]))
        finally:
            server.terminate()
            server.wait(timeout=10)
    assert boots[1] == boots[0] + 1


@pytest.mark.parametrize("args, named", [(["--port", "70000"], "--port 70000"), (["--port", "-1"], "--port -1"),
                                         (["--port", "0", "--option", "speed=inf"], "speed=inf"),
                                         (["--port", "0", "--option", "noise=nan"], "noise=nan"),
                                         (["--port", "0", "--option", "timescale=0"], "timescale=0")])
def test_sim_serve_refuses_bad_values_in_one_line(args, named):
    result = CliRunner().invoke(main, ["sim", "serve", "--robot", "six-rod", *args])
    assert result.exit_code == 1 and len(result.output.strip().splitlines()) == 1 and named in result.output


def test_a_person_typing_estop_with_extra_words_stops_the_robot(served):
    """`$5 ESTOP now` typed without checksum on a second connection: stopped, latched."""
    sim, server = served
    with Link.open(server.url, heartbeat=False) as owner:
        owner.request("CLEAR")
        with raw(server.url) as person:
            person.write(b"$5 ESTOP now\r")
            assert person.read_until(b"\n") == encode(5, "OK", "ignored=1")
        assert "ESTOP" in sim.firmware.latches
        with pytest.raises(FirmwareError, match="ESTOP"):
            owner.request("SET", 0, 250000)
    assert sim.firmware.stats.motion_commands == 0
