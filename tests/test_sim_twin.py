"""The simulated robot's physical twin: hidden parameters, relaxed shape, sensor noise, currents."""

import numpy as np
import pytest

from tenslab.drivers import protocol
from tenslab.drivers.codec import decode, encode
from tenslab.relax import relax
from tenslab.robots import load_robot
from tenslab.sim import Firmware, SimConfig, Twin, hidden_parameters
from tenslab.sim import twin as twin_module


def test_hidden_parameters_are_a_pure_function_of_robot_and_seed(six, twelve):
    a, b, c = hidden_parameters(six, 3), hidden_parameters(six, 3), hidden_parameters(six, 4)
    for name in ("spring_k", "spring_l0", "d_offset", "newton_per_mA", "current_offset_mA"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
        assert not np.array_equal(getattr(a, name), getattr(c, name))
    assert not np.array_equal(hidden_parameters(twelve, 3).d_offset[:24], a.d_offset)


@pytest.mark.parametrize("robot_name", ["six-rod", "twelve-rod"])
def test_hidden_deviations_have_the_stated_size(robot_name):
    robot = load_robot(robot_name)
    hidden = hidden_parameters(robot, 11)
    k_dev = hidden.spring_k / robot.spring_k - 1
    l0_dev = hidden.spring_l0 - robot.spring_l0
    for dev, bound in ((k_dev, twin_module.K_REL), (l0_dev, twin_module.L0_ABS), (hidden.d_offset, twin_module.OFFSET_ABS)):
        assert np.abs(dev).max() <= bound
        assert np.abs(dev).max() > 0.8 * bound  # uniform over the whole band, not a token deviation
    if robot.edge_kind == "spool":
        assert np.all(np.abs(hidden.spool_radius / 0.010 - 1) <= twin_module.RADIUS_REL)
    else:
        assert np.all(np.isnan(hidden.spool_radius))


def test_twin_relaxes_with_the_hidden_springs(six):
    hidden = hidden_parameters(six, 5)
    twin = Twin(six, hidden, np.random.default_rng(0), length_noise_m=0.0)
    d = six.d_neutral.copy()
    d[[0, 5, 17]] = [0.22, 0.25, 0.27]
    got = twin.equilibrium(d)
    # reference: the solver given the two cords of each edge in series (PAPER.md eq 10) by hand,
    # from its own cold start
    k1, k2 = hidden.spring_k.T
    reference = relax(six, d, k_eff=k1 * k2 / (k1 + k2), l0_sum=hidden.spring_l0.sum(axis=1))[0]
    nominal = relax(six, d)[0]
    assert got.converged and reference.converged
    assert np.abs(got.lengths - reference.lengths).max() < 1e-5
    assert np.abs(got.lengths - nominal.lengths).max() > 5e-4  # the hidden springs make a measurable difference


def test_twin_relaxes_only_when_the_actuation_changes(six):
    twin = Twin(six, hidden_parameters(six, 1), np.random.default_rng(0))
    d = six.d_neutral.copy()
    for _ in range(5):
        twin.sensed_lengths(d)
    assert twin.relaxations == 1
    d[3] = 0.25
    twin.sensed_lengths(d)
    twin.sensed_lengths(d)
    assert twin.relaxations == 2


def test_edge_length_sensors_have_about_1_mm_of_noise(six):
    twin = Twin(six, hidden_parameters(six, 2), np.random.default_rng(9))
    d = six.d_neutral.copy()
    truth = twin.equilibrium(d).lengths
    errors = np.array([twin.sensed_lengths(d) - truth for _ in range(200)]).ravel()  # 4800 readings
    # sample std of n normal readings: relative standard error 1/sqrt(2n) ~ 1 %: +-5 % is > 4 sigma
    assert abs(errors.std() / 1e-3 - 1) < 0.05
    assert abs(errors.mean()) < 1e-4


def test_spool_motor_current_follows_tension(twelve):
    """docs/drivers.md: spool current = zero-tension current + tension / (N per mA), +30 mA while
    moving, +400 mA against a jam. The tension is worked out here from the twin's shape and its
    hidden springs (eq 9, 11), not read from the twin."""
    hidden = hidden_parameters(twelve, 4)
    twin = Twin(twelve, hidden, np.random.default_rng(0), current_noise_mA=0.0,
                start=twelve.geometries["neutral_12cm"])
    idle = np.zeros(twelve.n_edges, bool)
    # every string at 16 cm: the twelve-rod is slack (docs/paper.md "Greedy search"), no tension, the offset alone
    np.testing.assert_allclose(twin.motor_currents(np.full(twelve.n_edges, 0.16), idle, idle),
                               hidden.current_offset_mA, atol=1e-9)
    d = np.full(twelve.n_edges, 0.10)
    x = twin.equilibrium(d).positions
    i, j = twelve.edges[:, 0], twelve.edges[:, 1]
    spring = np.linalg.norm(x[j] - x[i], axis=1) - d  # eq 11: one spring in series with the string
    k, l0 = hidden.spring_k[:, 0], hidden.spring_l0[:, 0]
    tension = np.where(spring > l0, k * (spring - l0), 0.0)  # eq 9
    assert tension.max() > 20.0  # the strings are loaded, so the check means something
    current = twin.motor_currents(d, idle, idle)
    np.testing.assert_allclose((current - hidden.current_offset_mA) * hidden.newton_per_mA, tension, atol=1e-6)
    moving, jammed = idle.copy(), idle.copy()
    moving[0], jammed[1] = True, True
    extra = twin.motor_currents(d, moving, jammed) - current
    np.testing.assert_allclose(extra[:2], [30.0, 400.0], atol=1e-9)
    assert not extra[2:].any()


def test_the_firmware_maps_units_to_true_lengths_through_the_hidden_offsets(six):
    firmware = Firmware(six, SimConfig(seed=6), t=0.0)
    np.testing.assert_allclose(firmware.true_d(0.0), six.d_neutral + firmware.hidden.d_offset, atol=1e-12)
    for ch in firmware.channels[:3]:
        cal = firmware.hidden.calibration(ch)
        assert cal.metres(250000) == pytest.approx(0.25 + firmware.hidden.d_offset[ch.index])


def test_spool_tension_through_the_true_calibration_matches_the_twin(twelve):
    firmware = Firmware(twelve, SimConfig(seed=2, current_noise=0.0), t=0.0)
    reply = decode(firmware.feed(encode(1, "CUR"), 0.0)[0].rstrip())
    currents = [int(v) for v in protocol.split_fields(reply.args)[0]]
    truth = firmware.twin.equilibrium(firmware.true_d(0.0)).tensions
    estimate = [firmware.hidden.calibration(ch).tension(c) for ch, c in zip(firmware.channels, currents)]
    # currents are whole mA on the wire: 0.5 mA x 0.105 N/mA at most
    np.testing.assert_allclose(estimate, truth, atol=0.06)
