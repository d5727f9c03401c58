"""The link over real pyserial ports to the simulated firmware: in-process sim://, loopback
socket:// and a pty. Faults are injected on the simulated wire, never by mocking the link."""

import time

import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)

import tenslab.sim
from tenslab.drivers import FirmwareError, Link, LinkDown, LinkTimeout, protocol
from tenslab.drivers.codec import encode
from tenslab.errors import TenslabError
from tenslab.sim.server import PtyBridge, SimServer

pytestmark = pytest.mark.usefixtures("fresh_sims")


def open_link(url, **kwargs):
    kwargs.setdefault("timeout", 0.05)
    return Link.open(url, **kwargs)


def wait_for(condition, seconds=2.0):
    """Poll until condition() holds (or give up); returns its last value."""
    end = time.monotonic() + seconds
    while not (value := condition()) and time.monotonic() < end:
        time.sleep(0.01)
    return value


def test_request_and_reply_with_handshake():
    url = sim_url(seed=3)
    with open_link(url) as link:
        assert link.hello["robot"] == "six-rod" and link.hello["sn"] == "SIM-six-rod-0003"
        reply = link.request("STAT")
        assert reply.fields["st"] == "RESET" and reply.frame.id > 0
        assert link.request("CHAN", 5).fields["edge"] == "2-8"
        assert link.stats.replied == 2 and link.stats.retries == 0


def test_a_refusal_is_a_firmware_error_with_its_code():
    with open_link(sim_url()) as link:
        with pytest.raises(FirmwareError) as info:
            link.request("SET", 0, 250000)  # the boot's RESET is not acknowledged yet
        assert info.value.code == protocol.Err.RESET and info.value.name == "RESET"
        with pytest.raises(FirmwareError) as info:
            link.request("NOPE")
        assert info.value.code == protocol.Err.UNKNOWN


def test_an_unanswered_idempotent_command_is_retried_then_times_out():
    url = sim_url()
    with open_link(url, retries=2, heartbeat=False) as link:
        sim = tenslab.sim.attach(url)
        sim.faults.drop = 1.0
        with pytest.raises(LinkTimeout, match="3 attempt"):
            link.request("PING")
        assert link.stats.attempts - 1 == 3  # (1 for the handshake)
        assert sim.stats.dropped_to_firmware == 3
        sim.faults.drop = 0.0
        link.request("PING")  # and the link carries on


def test_clear_is_never_retried():
    url = sim_url()
    with open_link(url, retries=5, heartbeat=False) as link:
        sim = tenslab.sim.attach(url)
        sim.faults.drop = 1.0
        with pytest.raises(LinkTimeout, match="not retried"):
            link.request("CLEAR")
        assert sim.stats.dropped_to_firmware == 1


def test_late_replies_are_matched_by_id_and_late_twins_dropped():
    url = sim_url()
    with open_link(url, timeout=0.05, retries=3, heartbeat=False) as link:
        sim = tenslab.sim.attach(url)
        sim.faults.delay, sim.faults.delay_s = 1.0, 0.08  # every reply late by more than the timeout
        reply = link.request("STAT")
        assert reply.fields["st"] == "RESET"
        assert link.stats.retries >= 1
        sim.faults.delay = 0.0
        assert wait_for(lambda: link.stats.stale_replies >= 1)  # the retry's own reply came too, and was dropped
        positions = link.request("POS")
        assert len(positions.values) == 24  # its own reply, not a stale STAT


def test_garbage_and_half_frames_are_skipped_and_the_stream_resynchronises():
    url = sim_url()
    with open_link(url, heartbeat=False) as link:
        sim = tenslab.sim.attach(url)
        sim.noise_to_host(b"\x00\xff line noise \r\n$9 OK*0000\n$12 OK t=5")  # noise, a bad frame, a half frame
        assert link.request("PING").frame.verb == "OK"
        assert wait_for(lambda: link.stats.garbage_bytes) >= len(b"\x00\xff line noise ")
        assert link.stats.bad_frames >= 2  # the bad checksum and the interrupted half frame
        assert link.request("STAT").fields["st"] == "RESET"


def test_corrupted_bytes_are_retried_at_once():
    url = sim_url(corrupt=0.01, seed=4)
    with open_link(url, retries=20, heartbeat=False) as link:  # a STAT exchange survives 1 % about half the time
        for _ in range(100):
            link.request("STAT")
        assert link.stats.naks > 0 and link.stats.failed == 0
        assert tenslab.sim.attach(url).stats.corrupted_bytes > 0


def test_reconnects_after_a_disconnect():
    url = sim_url()
    with open_link(url, heartbeat=False) as link:
        sim = tenslab.sim.attach(url)
        link.request("CLEAR")
        sim.unplug(0.2)
        assert link.request("STAT").fields["st"] == "READY"  # the same firmware, state kept
        assert link.stats.disconnects == 1 and link.stats.reconnects == 1
        assert link.stats.firmware_resets == 0


def test_a_long_disconnect_fails_the_command_and_the_link_recovers_later():
    url = sim_url()
    with open_link(url, heartbeat=False, reconnect_timeout=0.1) as link:
        sim = tenslab.sim.attach(url)
        sim.unplug(0.4)
        with pytest.raises(LinkDown):
            link.request("PING")
        time.sleep(0.4)
        link.request("PING")
        assert link.connected


def test_a_firmware_reset_is_noticed():
    url = sim_url()
    with open_link(url, heartbeat=False) as link:
        sim = tenslab.sim.attach(url)
        link.request("CLEAR")
        sim.reset_firmware()
        with pytest.raises(FirmwareError) as info:
            link.request("SET", 0, 250000)
        assert info.value.code == protocol.Err.RESET
        assert link.stats.firmware_resets == 1 and link.boot == "2"
        assert any(frame.args[:1] == ("BOOT",) for _, frame in link.events)


def test_the_heartbeat_keeps_the_watchdog_fed():
    url = sim_url(watchdog=0.4)
    with open_link(url) as link:  # heartbeat: a quarter of the watchdog
        assert link.heartbeat == pytest.approx(0.1)
        time.sleep(0.8)
        assert "WDOG" not in link.request("STAT").fields["latch"]
        assert link.stats.heartbeats >= 3


def test_a_silent_host_trips_the_watchdog_as_documented():
    url = sim_url(watchdog=0.3)
    with open_link(url, heartbeat=False) as link:
        link.request("CLEAR")
        link.request("SET", 0, 200000)  # 5 s of travel at 2 cm/s: still moving when the watchdog trips
        time.sleep(0.6)
        status = link.request("STAT").fields
        assert status["latch"] == "WDOG" and status["mv"] == "0"  # held, not moving
        (event,) = [frame for _, frame in link.events if frame.args[:1] == ("WDOG",)]
        assert protocol.split_fields(event.args)[1]["quiet"] == "300"  # tripped after exactly wd of silence
        with pytest.raises(FirmwareError) as info:
            link.request("SET", 0, 250000)
        assert info.value.code == protocol.Err.WDOG
        link.request("CLEAR")
        link.request("SET", 0, 250000)


def test_telemetry_arrives_unsolicited():
    url = sim_url()
    with open_link(url) as link:
        link.request("TELEM", 20)
        assert wait_for(lambda: link.telemetry)
        _, frame = link.telemetry
        assert frame.id == 0 and frame.verb == "TEL" and len(frame.args) == 3 + 24


def test_a_bad_sim_url_names_the_option():
    with pytest.raises(TenslabError, match="bogus"):
        Link.open("sim://six-rod?bogus=1")
    with pytest.raises(TenslabError, match="unknown robot"):
        Link.open("sim://seven-rod")


def test_socket_path_with_reconnect():
    sim = tenslab.sim.SimRobot(tenslab.robots.load_robot("six-rod"), tenslab.sim.SimConfig(seed=1))
    with SimServer(sim) as server:
        assert server.url.startswith("socket://127.0.0.1:")
        with open_link(server.url, timeout=0.2, heartbeat=False) as link:
            assert link.hello["sn"] == "SIM-six-rod-0001"
            link.request("CLEAR")
            sim.unplug(0.2)
            assert link.request("STAT").fields["st"] == "READY"
            assert link.stats.reconnects == 1
            assert server.clients >= 2


def test_the_server_binds_loopback_only():
    sim = tenslab.sim.SimRobot(tenslab.robots.load_robot("six-rod"))
    with pytest.raises(TenslabError, match="loopback"):
        SimServer(sim, host="0.0.0.0")


def test_nothing_listening_is_link_down():
    sim = tenslab.sim.SimRobot(tenslab.robots.load_robot("six-rod"))
    server = SimServer(sim)
    url = server.url
    server.stop()
    with pytest.raises(LinkDown):
        Link.open(url)


def test_pty_path_as_a_serial_terminal_sees_it():
    sim = tenslab.sim.SimRobot(tenslab.robots.load_robot("six-rod"), tenslab.sim.SimConfig(seed=2))
    with PtyBridge(sim) as pty:
        with open_link(pty.path, timeout=0.2) as link:
            assert link.hello["sn"] == "SIM-six-rod-0002"
            assert len(link.request("LEN").values) == 24
        # a person at a terminal: raw bytes, ESTOP typed without checksum, CR as end of line
        import serial
        with serial.Serial(pty.path, timeout=0.5) as terminal:
            terminal.write(b"$7 ESTOP\r")
            assert terminal.read_until(b"\n") == encode(7, "OK")
            terminal.write(encode(8, "STAT"))
            assert b"latch=ESTOP" in terminal.read_until(b"\n")
