"""Soak: thousands of commands over a bad wire (1 % of bytes corrupted and 1 % of frames lost,
each direction) with the cable pulled three times. Every command must end exactly once (done,
or a reported failure), the firmware must never receive an out-of-range length, and the link
must recover after every disconnect."""

import collections

import numpy as np
import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)

import tenslab.sim
from tenslab.drivers import FirmwareError, LengthOutOfRange, LinkError, connect
from tenslab.robots import load_robot
from tenslab.sim.server import SimServer

pytestmark = pytest.mark.usefixtures("fresh_sims")


def one_command(driver, rng):
    """A random command (one request each) as a runner or calibration sends them; some lengths out of range."""
    r = rng.random()
    if r < 0.35:
        driver.edges[int(rng.integers(len(driver.edges)))].target = rng.uniform(0.195, 0.305)  # ~9 % out of range
    elif r < 0.55:
        driver.set_all(rng.uniform(0.1995, 0.3005, len(driver.edges)))  # ~20 % hold one out-of-range length
    elif r < 0.70:
        driver.positions()
    elif r < 0.80:
        driver.status()
    else:
        driver.link.request(("LEN", "CUR", "PING")[int(rng.integers(3))])


def soak(driver, sim, n, unplug_at, seed):
    """Run n commands; outcome of each ("done" or the exception's name), and where each unplug was."""
    rng = np.random.default_rng(seed)
    driver.link.stats.requests_before_soak = driver.link.stats.requests  # the handshake's
    outcomes = []
    for i in range(n):
        if i in unplug_at:
            sim.unplug(0.1)
        try:
            one_command(driver, rng)
            outcomes.append("done")
        except (LinkError, LengthOutOfRange, FirmwareError) as exc:  # a reported failure; anything else is a bug
            outcomes.append(type(exc).__name__)
    return outcomes


def check(driver, sim, outcomes, n, unplug_at):
    counts = collections.Counter(outcomes)
    print(f"\n{n} commands: {dict(counts)}\nlink: {driver.link.stats}\nwire: {sim.stats}\n"
          f"firmware: {sim.firmware.stats}")
    stats = driver.link.stats
    # every command ended exactly once, and the link agrees about the ones that reached it
    assert len(outcomes) == n
    sent = n - counts["LengthOutOfRange"]
    assert stats.requests == stats.replied + stats.failed
    assert stats.requests - stats.requests_before_soak - stats.heartbeats - stats.heartbeat_failures == sent
    assert counts["LengthOutOfRange"] > n // 20  # the host-side limits were exercised ...
    assert sim.firmware.stats.range_refused == 0  # ... and no out-of-range length reached the firmware
    lo, hi = (np.array([getattr(ch, k) for ch in sim.firmware.channels]) for k in ("lo", "hi"))
    assert all(np.all((lo <= targets) & (targets <= hi)) for _, targets in sim.firmware.motion_log)
    assert counts["FirmwareError"] == 0  # no latch: the disconnects are shorter than the watchdog
    assert counts["done"] > 0.8 * sent  # the faults are heavy, not fatal
    # the link recovered after each disconnect: a command soon after it was done
    assert stats.disconnects == stats.reconnects == len(unplug_at)
    for i in unplug_at:
        assert "done" in outcomes[i:i + 5]
    assert sim.stats.corrupted_bytes > n / 2 and sim.stats.dropped_to_host + sim.stats.dropped_to_firmware > n / 50


def test_soak_in_process():
    n, unplug_at = 2000, (500, 1000, 1500)
    url = sim_url(seed=5, speed=0.5)
    with connect(url, timeout=0.03, retries=10) as driver:
        sim = tenslab.sim.attach(url)
        sim.faults.corrupt, sim.faults.drop = 0.01, 0.01  # after the handshake
        outcomes = soak(driver, sim, n, unplug_at, seed=1)
        check(driver, sim, outcomes, n, unplug_at)


def test_soak_over_the_socket():
    n, unplug_at = 300, (150,)
    sim = tenslab.sim.SimRobot(load_robot("six-rod"), tenslab.sim.SimConfig(seed=6, speed=0.5))
    with SimServer(sim) as server, connect(server.url, timeout=0.05, retries=10) as driver:
        sim.faults.corrupt, sim.faults.drop = 0.01, 0.01
        outcomes = soak(driver, sim, n, unplug_at, seed=2)
        check(driver, sim, outcomes, n, unplug_at)
