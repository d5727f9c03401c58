"""The stop path of the link (issue 18 item 6), against the simulated firmware through real
pyserial: a retried ESTOP is counted once, stops at once do not clobber each other, a failing
listener does not kill the reader, a stop while the port is being reopened waits for it."""

import threading
import time

import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)
from conftest import note

import tenslab.sim
from tenslab.drivers import Link, LinkDown

pytestmark = pytest.mark.usefixtures("fresh_sims")


def open_link(url, **kw):
    return Link.open(url, heartbeat=False, **kw)


def test_a_retried_estop_is_counted_once():
    url = sim_url(watchdog=30)
    sim = tenslab.sim.attach(url)
    with open_link(url) as link:
        sim.faults.delay, sim.faults.delay_s = 1.0, 0.35  # every reply later than the 0.25 s timeout
        link.request("ESTOP")
        assert link.stats.retries >= 1  # it was sent again (same id) ...
        sim.faults.delay = 0.0
        time.sleep(0.5)  # (the late twins drain)
        assert link.request("STAT").fields["estops"] == "1"  # ... and counted once
        link.emergency_stop(timeout=0.25)  # the urgent path: one id for all its attempts too
        assert sim.firmware.stats.estops == 2


def test_an_urgent_estop_retried_is_counted_once():
    url = sim_url(watchdog=30)
    sim = tenslab.sim.attach(url)
    with open_link(url) as link:
        sim.faults.delay, sim.faults.delay_s = 1.0, 0.35
        link.emergency_stop(timeout=0.25, attempts=4)
        sim.faults.delay = 0.0
        time.sleep(0.5)
        assert sim.firmware.stats.estops == 1


def test_two_emergency_stops_at_once_both_reach_the_firmware_in_milliseconds():
    url = sim_url(watchdog=30)
    took = []
    with open_link(url) as link:
        for _ in range(80):
            barrier = threading.Barrier(2)

            def stop():
                barrier.wait()
                started = time.monotonic()
                link.emergency_stop()
                took.append(time.monotonic() - started)
            threads = [threading.Thread(target=stop) for _ in range(2)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
    assert len(took) == 160 and tenslab.sim.attach(url).firmware.stats.estops == 160
    slow = [s for s in took if s >= 0.25]
    took.sort()
    note(f"stop path: 80 pairs of concurrent emergency_stop(): {len(slow)} of 160 >= 0.25 s; "
         f"median {took[80] * 1000:.1f} ms, slowest {took[-1] * 1000:.1f} ms")
    assert not slow


def test_a_listener_that_raises_does_not_stop_the_link():
    url = sim_url(watchdog=30)
    with open_link(url) as link:
        def broken(frame):
            raise RuntimeError("a bug in someone's callback")
        link.listeners.append(broken)
        link.request("TELEM", 20)  # an id-0 frame every 20 ms, each through the broken listener
        time.sleep(0.2)
        started = time.monotonic()
        assert link.request("PING").frame.verb == "OK"
        assert time.monotonic() - started < 0.25  # answered at once, not retried into a timeout
        assert link.stats.listener_errors >= 3 and link.connected


def test_an_estop_while_the_port_is_being_reopened_waits_for_it():
    url = sim_url(watchdog=30)
    sim = tenslab.sim.attach(url)
    with open_link(url) as link:
        sim.unplug(0.3)  # the cable out for 0.3 s: the reader sees the port fail
        deadline = time.monotonic() + 2
        while link.connected:
            assert time.monotonic() < deadline
            time.sleep(0.005)
        started = time.monotonic()
        link.emergency_stop()
        took = time.monotonic() - started
    assert "ESTOP" in sim.firmware.latches
    assert took < 1.0
    note(f"stop path: emergency_stop() with the port down for 0.3 s reached the firmware after {took * 1000:.0f} ms")


def test_an_estop_while_a_request_reopens_the_port_waits_for_it():
    url = sim_url(watchdog=30)
    sim = tenslab.sim.attach(url)
    with open_link(url) as link:
        sim.unplug(0.3)
        while link.connected:
            time.sleep(0.005)
        request = threading.Thread(target=link.request, args=("PING",))  # it reopens the port
        request.start()
        time.sleep(0.02)
        link.emergency_stop()
        request.join()
    assert "ESTOP" in sim.firmware.latches


def test_an_estop_on_a_port_that_stays_gone_fails_after_a_bounded_wait():
    url = sim_url(watchdog=30)
    sim = tenslab.sim.attach(url)
    with open_link(url) as link:
        sim.unplug(5.0)
        while link.connected:
            time.sleep(0.005)
        started = time.monotonic()
        with pytest.raises(LinkDown, match="ESTOP: the link is down"):
            link.emergency_stop(port_wait=0.5)
        assert 0.4 < time.monotonic() - started < 1.5
