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


class SteppedClock:
    """The hub's injected clock: the wall clock plus the time a test skips (`jump`), so a
    watchdog's second passes at once and exactly, with no sleep standing in for it."""

    def __init__(self):
        self.skipped = 0.0

    def __call__(self) -> float:
        return time.monotonic() + self.skipped

    def jump(self, seconds: float) -> None:
        self.skipped += seconds


@pytest.fixture
def clock():
    return SteppedClock()


@pytest.fixture
def served(clock):
    sim = SimRobot(load_robot("six-rod"), SimConfig(speed=0.5, watchdog=1.0), clock=clock)
    with SimServer(sim) as server:
        yield sim, server


def wait_until(condition, what, timeout=10.0):
    """Poll (the server's threads act on their own); fail naming `what` after `timeout`."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.005)


def connections(sim) -> int:
    return len(sim._connections)  # the hub's open connections (the server closes one on EOF)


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
        wait_until(lambda: connections(sim) == 2, "the second client's connection")
        late.write(encode(7, "SET", 0, 205000))  # sent while A owns motion; B never reads, and goes
        late.close()
        wait_until(lambda: connections(sim) == 1, "the server to close the departed client")
    wait_until(lambda: connections(sim) == 0, "the owner's close")  # in the issue, the queued SET ran now
    with Link.open(server.url, heartbeat=False) as third:
        third.request("STAT")
    np.testing.assert_array_equal(sim.true_d(), before)
    assert sim.firmware.stats.motion_commands == 0


def test_an_observers_frames_do_not_feed_the_owners_watchdog(served, clock):
    sim, server = served
    with Link.open(server.url, heartbeat=False) as owner:
        owner.request("PING")
        with Link.open(server.url, heartbeat=False) as observer:  # an observer pinging all along
            for _ in range(5):  # every 0.3 s for 1.5 s: each ping would keep a 1 s watchdog from tripping
                clock.jump(0.3)
                observer.request("PING")
        assert "WDOG" in owner.request("STAT").fields["latch"]
        assert sim.firmware.stats.motion_commands == 0


def latches(url) -> str:
    with raw(url) as port:
        return protocol.split_fields(exchange(port, 1, "STAT").args)[1]["latch"]


def test_a_clean_close_says_bye_and_leaves_no_watchdog_latch(served, clock):
    sim, server = served
    with Link.open(server.url) as link:
        link.request("CLEAR")
    wait_until(lambda: connections(sim) == 0, "the link's close")
    clock.jump(1.3)  # longer than the watchdog
    assert latches(server.url) == "-"
    # a host that vanishes (no BYE) still trips it
    port = raw(server.url)
    exchange(port, 1, "PING")
    port.close()
    wait_until(lambda: connections(sim) == 0, "the vanished host's close")
    clock.jump(1.3)
    assert "WDOG" in latches(server.url)


def test_two_moves_in_a_row_succeed(served, clock):
    sim, server = served
    for cm in (25, 24):
        result = CliRunner().invoke(main, ["move", "--port", server.url, "--ramp-speed", "50", f"1-5={cm}"])
        assert result.exit_code == 0, result.output
        wait_until(lambda: connections(sim) == 0, "the move's close")
        clock.jump(1.3)  # the watchdog's time between two commands of a lab day
        assert latches(server.url) == "-"  # the move said BYE: no watchdog latch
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
        port.write(encode(1, "STAT"))  # answered after every reply to the flood: read up to it
        decoder, replies, stat, deadline = Decoder(), b"", None, time.monotonic() + 30
        while stat is None:
            assert time.monotonic() < deadline, "no reply to STAT after the flood"
            chunk = port.read(65536)
            stat = next((item for item in decoder.feed(chunk) if getattr(item, "id", None) == 1), None)
            replies += chunk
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
        stat = exchange(port, 2, "STAT")  # one line at a time, in order: it follows the ESTOP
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
