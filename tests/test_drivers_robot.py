"""The edge drivers and the robot-level driver, against the simulated firmware through pyserial."""

import threading
import time

import numpy as np
import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)

import tenslab.sim
from tenslab.drivers import (
    ChannelInfo,
    DriverError,
    FirmwareError,
    GuardTripped,
    LengthOutOfRange,
    LinearActuatorEdge,
    LinearCalibration,
    Link,
    RobotDriver,
    SpoolCalibration,
    SpoolMotorEdge,
    connect,
    protocol,
)
from tenslab.errors import TenslabError

pytestmark = pytest.mark.usefixtures("fresh_sims")

FAST = {"speed": 0.5}  # m/s: moves take tens of ms, so the tests stay quick


def lin_channel(**kw):
    return ChannelInfo(**{"index": 0, "kind": "lin", "lo": 200000, "hi": 300000, "speed": 20000, **kw})


def spool_channel(**kw):
    return ChannelInfo(**{"index": 0, "kind": "spool", "lo": 0, "hi": 5215, "speed": 1304, "counts_per_rev": 4096,
                          "radius_m": 0.010, "zero_m": 0.08, **kw})


# -- edges: units, calibration, limits (no link needed) ---------------------------------
def test_linear_edge_converts_through_its_calibration():
    edge = LinearActuatorEdge(lin_channel(), LinearCalibration(metres_per_unit=1e-6, offset_m=0.001))
    assert edge.to_units(0.25) == 249000
    assert edge.to_metres(249000) == pytest.approx(0.25)
    assert edge.range_m == pytest.approx((0.201, 0.30))  # the firmware's 200000 um is 20.1 cm here
    assert edge.speed_m_s == pytest.approx(0.02)


def test_spool_edge_converts_length_to_counts_through_radius_and_zero():
    edge = SpoolMotorEdge(spool_channel())
    per_count = 2 * np.pi * 0.010 / 4096
    assert edge.to_units(0.12) == round(0.04 / per_count)
    assert edge.to_metres(4096) == pytest.approx(0.08 + 2 * np.pi * 0.010)  # one turn of string
    assert edge.calibration.angle_rad(1024) == pytest.approx(np.pi / 2)
    assert edge.range_m[0] == pytest.approx(0.08) and edge.range_m[1] == pytest.approx(0.16, abs=per_count)


def test_spool_tension_from_current_and_the_over_tension_guard():
    edge = SpoolMotorEdge(spool_channel(), SpoolCalibration(newton_per_mA=0.1, current_offset_mA=20.0),
                          max_tension_N=30.0)
    assert edge.tension(220.0) == pytest.approx(20.0)
    assert edge.tension(5.0) == 0.0  # no negative tension
    edge.check(300.0)  # 28 N: fine
    with pytest.raises(GuardTripped, match="above its limit"):
        edge.check(400.0)


@pytest.mark.parametrize("metres", [0.1999, 0.3001, float("nan"), float("inf")])
def test_lengths_outside_the_range_raise(metres):
    with pytest.raises(LengthOutOfRange):
        LinearActuatorEdge(lin_channel()).to_units(metres)


def test_host_limits_narrow_the_firmware_range():
    edge = LinearActuatorEdge(lin_channel(), limits=(0.22, 0.28))
    edge.to_units(0.22)
    with pytest.raises(LengthOutOfRange, match=r"\[22, 28\] cm"):
        edge.to_units(0.21)


def test_properties_validate_what_they_are_given():
    edge = LinearActuatorEdge(lin_channel())
    with pytest.raises(DriverError, match="LinearCalibration"):
        edge.calibration = SpoolCalibration()
    with pytest.raises(DriverError, match="min < max"):
        edge.limits = (0.3, 0.2)
    with pytest.raises(DriverError, match="positive"):
        LinearCalibration(metres_per_unit=0.0)
    with pytest.raises(DriverError, match="max_tension_N"):
        SpoolMotorEdge(spool_channel(), max_tension_N=-1)
    with pytest.raises(DriverError, match="not 'spool'"):
        SpoolMotorEdge(lin_channel())


# -- the robot driver -------------------------------------------------------------------
def test_handshake_and_the_boot_is_acknowledged():
    with connect(sim_url(seed=8)) as driver:
        hs = driver.handshake
        assert (hs.protocol, hs.robot, hs.n_channels, hs.serial) == (1, "six-rod", 24, "SIM-six-rod-0008")
        assert hs.channels[0].edge == driver.robot.edge_name(0) and hs.watchdog_s == 1.0
        assert driver.status().latches == ()
        assert [e.name for e in driver.edges] == driver.robot.edge_names()


def test_an_emergency_stop_is_not_cleared_by_connecting():
    url = sim_url()
    with connect(url) as driver:
        driver.estop()
    with connect(url) as driver:  # a new session on the same robot
        assert driver.status().latches == ("ESTOP",)


def test_command_reaches_the_target_and_measure_reads_everything():
    url = sim_url(seed=2, **FAST)
    with connect(url) as driver:
        target = driver.robot.d_neutral.copy()
        target[[0, 7, 13]] = [0.21, 0.245, 0.27]
        driver.command(target, ramp_speed=0.5)
        m = driver.measure()
        sim = tenslab.sim.attach(url)
        np.testing.assert_allclose(m.d, target, atol=1e-4)  # 20 um position-sensor noise
        assert m.status.state == "READY" and not m.status.moving.any()
        truth = sim.firmware.twin.equilibrium(sim.true_d()).lengths
        assert np.abs(m.edge_lengths - truth).max() < 5e-3  # 1 mm sensor noise, 24 edges
        assert np.all(np.isnan(m.tensions))  # linear actuators: no tension estimate
        assert set(m.firmware_ms) == {"POS", "LEN", "CUR"}
        # the hidden zero offsets: commanded d is not the true d, by up to 2 mm
        offsets = sim.true_d() - target
        assert 5e-4 < np.abs(offsets).max() < 2.2e-3


def test_ramps_are_straight_rate_limited_and_end_on_the_target():
    url = sim_url(**FAST)
    with connect(url, heartbeat=False) as driver:
        driver.ramp_interval = 0.02
        start = driver.positions()
        target = driver.robot.d_neutral.copy()
        target[:6] = [0.20, 0.22, 0.24, 0.26, 0.28, 0.25]
        driver.command(target, ramp_speed=0.5)
        log = list(tenslab.sim.attach(url).firmware.motion_log)
    sent = np.array([targets for _, targets in log]) * 1e-6  # lin: um -> nominal m
    times = np.array([t for t, _ in log])
    assert len(sent) >= 5
    steps = np.abs(np.diff(np.vstack([start, sent]), axis=0)).max(axis=1)
    assert steps.max() <= 0.5 * 0.02 + 2e-6  # no step longer than ramp_speed x interval (+ rounding)
    assert np.diff(times).min() >= 0.02 * 0.5  # paced, never a burst to catch up (0.5: scheduling jitter)
    moving = np.abs(target - start) > 0.01  # (the others only take up the position sensor's noise)
    fraction = (sent[:, moving] - start[moving]) / (target - start)[moving]
    assert np.ptp(fraction, axis=1).max() < 5e-3  # every edge the same share of the way (+ sensor noise)
    np.testing.assert_allclose(sent[-1], target, atol=1e-6)


def test_readings_mid_move_show_the_actuators_on_their_way():
    url = sim_url(speed=0.05)
    with connect(url) as driver:
        target = driver.robot.d_neutral.copy()
        target[0] = 0.20  # 10 cm at 5 cm/s: 2 s
        driver.set_all(target)
        time.sleep(0.3)
        m = driver.measure()
        assert 0.21 < m.d[0] < 0.295 and m.status.moving[0]
        driver.hold()


def test_out_of_range_lengths_raise_before_anything_is_sent():
    url = sim_url(**FAST)
    with connect(url) as driver:
        firmware = tenslab.sim.attach(url).firmware
        d = driver.robot.d_neutral.copy()
        d[4] = 0.305
        for attempt in (lambda: driver.command(d), lambda: driver.set_all(d),
                        lambda: setattr(driver.edges[4], "target", 0.19)):
            with pytest.raises(LengthOutOfRange, match=driver.edges[4].name):
                attempt()
        assert firmware.stats.motion_commands == 0 and firmware.stats.range_refused == 0


def test_edge_target_and_position_over_the_link():
    url = sim_url(**FAST)
    with connect(url) as driver:
        edge = driver.edges[3]
        edge.target = 0.23
        driver.wait_settled(1.0)
        assert edge.position == pytest.approx(0.23, abs=1e-4) and edge.target == 0.23


def test_emergency_stop_refuses_motion_until_cleared():
    with connect(sim_url(**FAST)) as driver:
        driver.estop()
        d = driver.robot.d_neutral.copy()
        d[0] = 0.25
        with pytest.raises(FirmwareError) as info:
            driver.command(d)
        assert info.value.code == protocol.Err.ESTOP
        assert driver.measure().status.state == "ESTOP"  # readings still work
        driver.clear()
        driver.command(d, ramp_speed=0.5)
        assert driver.positions()[0] == pytest.approx(0.25, abs=1e-4)


def test_a_silent_host_is_held_by_the_watchdog_and_refused_until_cleared():
    with connect(sim_url(watchdog=0.3, speed=0.05)) as driver:
        d = driver.robot.d_neutral.copy()
        d[0] = 0.20
        driver.set_all(d)
        driver.link.pause_heartbeat()
        time.sleep(0.7)
        stopped = driver.measure()
        assert stopped.status.latches == ("WDOG",) and not stopped.status.moving.any()
        assert 0.20 + 1e-3 < stopped.d[0] < 0.30 - 1e-3  # stopped on the way
        with pytest.raises(FirmwareError, match="WDOG"):
            driver.command(d)
        driver.link.pause_heartbeat(False)
        driver.clear()
        d[0] = stopped.d[0] - 0.005
        driver.command(d, ramp_speed=0.5)
        assert driver.positions()[0] == pytest.approx(d[0], abs=1e-4)


def test_a_stalled_channel_is_reported_with_its_edge():
    url = sim_url(**FAST)
    with connect(url) as driver:
        tenslab.sim.attach(url).jam(5)
        d = driver.robot.d_neutral.copy()
        d[5] = 0.22
        with pytest.raises(GuardTripped, match=f"stalled: {driver.edges[5].name}"):
            driver.command(d, ramp_speed=0.5)
        assert driver.status().faults[5]


def test_spool_driver_estimates_tension_and_guards_it():
    url = sim_url("twelve-rod", seed=3, **FAST)
    with connect(url) as driver:
        sim = tenslab.sim.attach(url)
        truth_cal = [sim.firmware.hidden.calibration(ch) for ch in driver.handshake.channels]
        for edge, cal in zip(driver.edges, truth_cal):
            edge.calibration = cal
        m = driver.measure()
        tensions = sim.firmware.twin.equilibrium(sim.true_d()).tensions
        np.testing.assert_allclose(m.tensions, tensions, atol=1.0)  # 2 mA noise x 0.1 N/mA, 4 sigma
        np.testing.assert_allclose(m.d, sim.true_d(), atol=2e-5)  # true calibration: true lengths
        for edge in driver.edges:
            edge.max_tension_N = tensions.max() + 5.0
        d = driver.robot.d_neutral.copy()
        d[:8] = 0.09  # pulling strings in raises their tension past the guard
        with pytest.raises(GuardTripped, match="above its limit"):
            driver.command(d, ramp_speed=0.5)
        assert not driver.status().moving.any()  # the guard told the robot to hold


def test_a_firmware_reset_mid_session_is_reported_not_ignored():
    url = sim_url(**FAST)
    with connect(url) as driver:
        tenslab.sim.attach(url).reset_firmware()
        d = driver.robot.d_neutral.copy()
        d[0] = 0.26
        with pytest.raises(FirmwareError, match="RESET"):
            driver.command(d)
        assert driver.link.stats.firmware_resets == 1
        driver.clear()
        driver.command(d, ramp_speed=0.5)


def test_a_robot_that_does_not_match_the_firmware_is_refused():
    with pytest.raises(TenslabError, match="24 channels"):
        connect(sim_url(), robot="twelve-rod")


def test_measure_from_another_thread_while_commanding():
    """The link serialises requests: a monitor thread can read while the ramp runs."""
    url = sim_url(speed=0.2)
    with connect(url) as driver:
        readings, errors = [], []

        def monitor():
            try:
                for _ in range(10):
                    readings.append(driver.measure())
            except Exception as exc:  # noqa: BLE001 (the test reports it)
                errors.append(exc)

        thread = threading.Thread(target=monitor)
        d = driver.robot.d_neutral.copy()
        d[:3] = 0.25
        thread.start()
        driver.command(d, ramp_speed=0.2)
        thread.join()
        assert not errors and len(readings) == 10


def test_range_ends_within_half_a_firmware_unit_are_accepted(fresh_sims):  # noqa: F811 (the fixture)
    """A spool's last encoder count is 15.9997 cm: the paper's 16 cm strings must still go
    (to that count), and a length a whole unit beyond it must not."""
    from tenslab.drivers import connect
    from tenslab.drivers.errors import LengthOutOfRange
    from tenslab.policies import load_policy

    driver = connect(sim_url("twelve-rod"))
    try:
        edge = driver.edges[0]
        lo, hi = edge.range_m
        assert hi < 0.16  # the quantised end of the range
        assert edge.to_units(0.16) == edge.channel.hi
        unit = abs(edge.to_metres(1) - edge.to_metres(0))
        with pytest.raises(LengthOutOfRange):
            edge.to_units(hi + 1.5 * unit)
        driver.units(load_policy("table4-mgmc-pd").d)  # has 16 cm strings: every one accepted
    finally:
        driver.close()


class ManualClock:
    """A clock that only moves when slept on: the driver's pacing without the wall clock's jitter."""

    def __init__(self):
        self.now, self.pauses = 100.0, []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.pauses.append(seconds)
        self.now += seconds


def test_ramps_are_paced_by_the_injected_clock():
    url = sim_url(**FAST)
    clock = ManualClock()
    with Link.open(url, heartbeat=False) as link:
        driver = RobotDriver(link, clock=clock, sleep=clock.sleep)
        driver.ramp_interval = 0.02
        start = driver.positions()
        target = start.copy()
        target[0] = start[0] - 0.05  # 5 cm at 0.5 m/s in 20 ms steps of 1 cm: 5 steps
        driver.command(target, ramp_speed=0.5, wait=False)
        steps = len(tenslab.sim.attach(url).firmware.motion_log)
    assert steps in (5, 6)  # 5 cm in steps of at most 1 cm (6: the sensed start is a hair further)
    assert clock.pauses == pytest.approx([0.02] * (steps - 1))  # a whole interval between steps, none after


def test_wait_settled_gives_up_after_the_timeout_of_the_injected_clock():
    url = sim_url(speed=0.01)
    clock = ManualClock()
    with Link.open(url, heartbeat=False) as link:
        driver = RobotDriver(link, clock=clock, sleep=clock.sleep)
        target = driver.robot.d_neutral.copy()
        target[0] = 0.20  # 5 cm at 1 cm/s: still moving when the (injected) 0.5 s run out
        driver.set_all(target)
        with pytest.raises(GuardTripped, match="still moving after 0.5 s"):
            driver.wait_settled(0.5, poll=0.1)
    assert sum(clock.pauses) == pytest.approx(0.5, abs=0.1 + 1e-9) and len(clock.pauses) in (5, 6)
