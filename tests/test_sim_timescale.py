"""The simulated robot's time scale (`sim://six-rod?timescale=20`): its clock, motion and
watchdog run that many times the wall clock; the host paces its heartbeat and ramps by it."""

import math
import time

import numpy as np
import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)

import tenslab.sim
from tenslab.drivers import Link, connect
from tenslab.errors import TenslabError

pytestmark = pytest.mark.usefixtures("fresh_sims")


def _firmware_ms(link) -> int:
    return int(link.request("STAT").fields["t"])


def test_the_firmware_clock_runs_timescale_times_the_wall_clock():
    with Link.open(sim_url(timescale=20), heartbeat=False) as link:
        assert link.timescale == 20 and link.hello["ts"] == "20"
        before = time.monotonic()
        first = _firmware_ms(link)
        inner = time.monotonic()
        time.sleep(0.1)
        outer_start = time.monotonic()
        second = _firmware_ms(link)
        after = time.monotonic()
    # the firmware's elapsed ms lie between 20x the wall time certainly between the two
    # readings and 20x the wall time around them (1 ms rounding each side)
    assert 20 * (outer_start - inner) * 1000 - 2 <= second - first <= 20 * (after - before) * 1000 + 2


def test_a_real_time_robot_says_no_timescale():
    with Link.open(sim_url(), heartbeat=False) as link:
        assert "ts" not in link.hello and link.timescale == 1.0


def test_the_watchdog_runs_on_the_firmware_clock():
    url = sim_url(timescale=20, watchdog=1.0)
    with Link.open(url, heartbeat=False) as link:
        link.request("PING")
        time.sleep(0.25)  # 5 s of the firmware's time: its 1 s watchdog has tripped
        assert "WDOG" in link.request("STAT").fields["latch"].split(",")


def test_the_heartbeat_keeps_a_fast_watchdog_quiet():
    url = sim_url(timescale=20, watchdog=4.0)  # 0.2 s of wall clock
    with Link.open(url) as link:
        assert link.heartbeat == pytest.approx(0.05)
        time.sleep(0.5)
        assert "WDOG" not in link.request("STAT").fields["latch"].split(",")


def test_motion_runs_on_the_firmware_clock_and_the_driver_ramps_by_it():
    url = sim_url(timescale=20, watchdog=20.0)  # 2 cm/s actuators: 5 cm takes 2.5 s of robot time
    sim = tenslab.sim.attach(url)
    with connect(url) as driver:
        d = driver.present_actuation()
        d[0] -= 0.05
        before = sim.firmware.stats.motion_commands
        started = time.monotonic()
        driver.command(d, ramp_speed=0.02)
        wall = time.monotonic() - started
        sent = sim.firmware.stats.motion_commands - before
        truth = sim.true_d()
        interval = driver.ramp_interval
    np.testing.assert_allclose(truth[0] - sim.firmware.hidden.d_offset[0], d[0], atol=1e-4)
    # the ramp is the robot's 2 cm/s: 2.5 s of its clock, 2.5 / 20 = 0.125 s of wall clock, so
    # ceil(0.125 / 0.05) = 3 SETALLs one interval apart (at the wall clock's pace it would be 50
    # over 2.5 s); each covers at most 2 cm/s x 0.05 s x 20 = 2 cm of the 5
    robot_seconds = 0.05 / 0.02
    assert sent == math.ceil(robot_seconds / 20 / interval) == 3
    assert wall < robot_seconds / 2  # far below the 2.5 s a real-time ramp takes
    print(f"\n5 cm at 2 cm/s of robot time (2.5 s) took {wall:.2f} s of wall clock at timescale=20, {sent} SETALLs")


@pytest.mark.parametrize("option", ["timescale=0", "timescale=-2", "timescale=inf", "speed=inf", "noise=nan"])
def test_bad_time_scales_and_non_finite_options_are_refused_naming_the_option(option):
    key = option.split("=")[0]
    with pytest.raises(TenslabError, match=f"sim option {key}="):
        tenslab.sim.attach(f"sim://six-rod?{option}")


def test_without_watchdog_option_the_watchdog_is_a_second_of_wall_clock():
    """A loaded machine pauses a host for tens of ms: a time-scaled robot keeps the real one's 1 s."""
    from tenslab.sim import SimConfig
    assert SimConfig().watchdog == 1.0
    assert SimConfig(timescale=20).watchdog == 20.0
    assert SimConfig(timescale=20, watchdog=1.0).watchdog == 1.0
    with Link.open(sim_url(timescale=20), heartbeat=False) as link:
        assert link.hello["wd"] == "20000"  # firmware ms: 1 s of wall clock at 20x


def test_the_calibration_settle_wait_is_robot_time():
    """`tenslab calibrate --settle 1` on a robot at timescale=20 waits 1 s of the robot's clock."""
    from tenslab.calibration.record import DriverMeasurer
    waits = []
    for timescale in (1, 20):
        with connect(sim_url(timescale=timescale)) as driver:
            measurer = DriverMeasurer(driver, ramp_speed=0.02, settle_s=1.0, sleep=waits.append)
            readings = measurer.measure(driver.present_actuation(), repeats=2)
        assert readings.lengths.shape == (1, 2, driver.robot.n_edges)
    assert waits == [1.0, 0.05]
