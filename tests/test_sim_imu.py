"""The IMU (docs/protocol.md "IMU") through real pyserial, on both twins, and without one.

Reference: the robot stands on its first polygon, so gravity in the body frame must point
along that polygon's outward normal, computed here from the twin's own relaxed nodes in the
body frame (the robot file's initial geometry's frame) - independent of the IMU's code path
(scipy's Kabsch fit), which never looks at polygons."""

import numpy as np
import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)

from tenslab.drivers import connect
from tenslab.drivers.link import Link
from tenslab.errors import TenslabError
from tenslab.relax import relax
from tenslab.robots import load_robot
from tenslab.sim.twin import hidden_parameters


def outward_normal_in_body_frame(robot, positions, base):
    """The base polygon's outward unit normal, in the initial geometry's frame (Kabsch by SVD here)."""
    body = robot.initial_positions - robot.initial_positions.mean(axis=0)
    now = positions - positions.mean(axis=0)
    u, _, vt = np.linalg.svd(now.T @ body)
    rot = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt  # body -> now
    poly = now[list(base)]
    normal = np.cross(poly[1] - poly[0], poly[2] - poly[0])
    normal *= np.sign(normal @ (poly.mean(axis=0)))  # away from the centre
    return rot.T @ (normal / np.linalg.norm(normal))


def angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def _at_rest(driver, tol=2e-3, wait_s=10.0):
    """A measurement once two readings in a row give |f| = g within tol: the plant twin runs
    dynamically, and the robot set down on its base rocks a little before it rests."""
    import time
    deadline, previous = time.monotonic() + wait_s, False
    while True:
        m = driver.measure()
        now = abs(np.linalg.norm(m.imu.specific_force) - 9.81) < tol
        if (now and previous) or time.monotonic() > deadline:
            return m
        previous = now
        time.sleep(0.1)


@pytest.mark.parametrize("physics", ["relax", "mujoco"])
def test_imu_at_rest_reads_gravity_towards_the_base(fresh_sims, physics):  # noqa: F811 (the fixture)
    six = load_robot("six-rod")
    with connect(sim_url(seed=1, physics=physics)) as driver:
        driver.clear()
        assert driver.handshake.imu
        m = _at_rest(driver)
    imu = m.imu
    assert np.linalg.norm(imu.quaternion) == pytest.approx(1.0, abs=3e-6)  # 4 components rounded to 1e-6
    assert np.linalg.norm(imu.specific_force) == pytest.approx(9.81, abs=2e-3)  # at rest: g (1 mm/s^2 steps)
    # the reference shape: the simulated robot's true springs and actuator zeros (the hidden truth)
    hidden = hidden_parameters(six, 1)
    true = six.with_springs(hidden.spring_k, hidden.spring_l0)
    shape = relax(true, six.d_neutral + hidden.d_offset, tol=1e-9, max_iter=100_000).positions[0]
    down = outward_normal_in_body_frame(six, shape, six.polygons[next(iter(six.polygons))][0])
    angle = angle_deg(imu.gravity_direction, down)
    print(f"{physics}: |q| = {np.linalg.norm(imu.quaternion):.7f}, |f| = {np.linalg.norm(imu.specific_force):.4f} "
          f"m/s^2, gravity vs the base's normal {angle:.3f} deg")
    assert angle < (0.05 if physics == "relax" else 0.5)  # the plant sags under its weight, the solver's twin not
    assert imu.firmware_ms >= m.firmware_ms["CUR"]  # read after the currents, in one measure()


def test_a_firmware_without_imu_is_never_asked_and_says_unknown(fresh_sims):  # noqa: F811 (the fixture)
    url = sim_url(seed=1, imu=0)
    with connect(url) as driver:
        assert not driver.handshake.imu
        assert driver.measure().imu is None
        assert driver.imu() is None
    link = Link.open(url)
    try:
        with pytest.raises(TenslabError, match="UNKNOWN"):
            link.request("IMU")
    finally:
        link.close()
