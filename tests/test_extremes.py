"""Numerical stability at the edges of the solver's range (issue 7).

Each case either converges (and then agrees with the independent reference solver) or
returns converged = False with a reason. Never NaN, never an undocumented exception.
Out-of-physics input (NaN, k <= 0, ...) raises TenslabError, naming it.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tenslab.errors import TenslabError
from tenslab.relax import relax, stable_time_step
from tenslab.relax.reference import relax_reference

ROBOTS = ["six", "twelve"]


def check_sane(batch):
    """The invariant every result keeps: finite numbers, and a reason when not converged."""
    for r in batch:
        assert np.all(np.isfinite(r.positions)) and np.all(np.isfinite(r.lengths))
        assert np.all(np.isfinite(r.tensions)) and np.isfinite(r.energy_springs)
        assert r.message
        if not r.converged:
            assert r.status in ("max_iter", "diverged", "not_finite")


def check_against_reference(robot, d, result, atol=1e-6, **params):
    ref = relax_reference(robot, d, **params)
    assert ref.converged, ref.message
    assert np.max(np.abs(result.lengths - ref.lengths)) < atol


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("corner", ["min", "max"])
def test_every_actuator_at_a_limit(robot_name, corner, request):
    robot = request.getfixturevalue(robot_name)
    d = robot.d_min if corner == "min" else robot.d_max
    batch = relax(robot, d, tol=1e-9)
    check_sane(batch)
    r = batch[0]
    assert r.converged, r.message
    if r.n_slack < robot.n_edges:
        check_against_reference(robot, d, r)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_random_corners_of_the_actuation_box(six, twelve, seed):
    rng = np.random.default_rng(seed)
    for robot in (six, twelve):
        d = np.where(rng.random((4, robot.n_edges)) < 0.5, robot.d_min, robot.d_max)
        batch = relax(robot, d, tol=1e-9)
        check_sane(batch)
        assert batch.converged.all(), [r.message for r in batch if not r.converged]
        r = batch[0]
        if r.unique:
            check_against_reference(robot, d[0], r)


def test_fully_slack_structures(six, twelve):
    # six-rod with cords longer than any edge can be: nothing holds it, nothing moves it
    batch = relax(six, six.d_neutral, l0_sum=np.full(six.n_edges, 1.0))
    check_sane(batch)
    r = batch[0]
    assert r.converged and r.n_slack == six.n_edges and not r.unique
    assert np.all(r.tensions == 0) and r.energy_springs == 0
    r = relax(twelve, np.full(twelve.n_edges, 0.16), twelve.geometries["regular"])[0]
    assert r.converged and r.n_slack == twelve.n_edges and not r.unique


@pytest.mark.parametrize("k", [1.0, 10.0, 1e3, 1e5, 1e6])
def test_stiffness_from_1_to_1e6_N_per_m(six, k):
    d = np.random.default_rng(11).uniform(six.d_min, six.d_max, six.n_edges)
    tol = 1e-9 * max(k / 1e3, 1e-3)  # same relative accuracy: forces scale with k
    batch = relax(six, d, k_eff=np.full(six.n_edges, k), tol=tol)
    check_sane(batch)
    r = batch[0]
    assert r.converged, r.message
    check_against_reference(six, d, r, k_eff=np.full(six.n_edges, k))


def test_rest_length_near_zero(six):
    d = np.random.default_rng(12).uniform(six.d_min, six.d_max, six.n_edges)
    l0 = np.full(six.n_edges, 1e-9)
    r = relax(six, d, l0_sum=l0, tol=1e-9)[0]
    assert r.converged, r.message
    check_against_reference(six, d, r, l0_sum=l0)


@pytest.mark.parametrize("scale", [0.25, 0.5, 2.0, 4.0])
def test_rods_far_longer_or_shorter_than_nominal(six, scale):
    d = np.random.default_rng(13).uniform(six.d_min, six.d_max, six.n_edges)
    rods = np.full(len(six.rods), six.rod_length * scale)
    x0 = six.initial_positions * scale
    batch = relax(six, d, x0, rod_length=rods, tol=1e-9)
    check_sane(batch)
    r = batch[0]
    assert r.converged, r.message
    assert r.rod_error < 1e-9
    if r.unique:
        check_against_reference(six, d, r, rod_length=rods, x0=x0)
    else:
        assert r.n_slack > 0  # short rods: the cords cannot all be taut


def test_near_coincident_nodes(six):
    x0 = six.initial_positions.copy()
    x0[4] = x0[0] + 1e-9  # node 5 on node 1 (a cable joins them: zero length, no direction)
    d = np.random.default_rng(14).uniform(six.d_min, six.d_max, six.n_edges)
    batch = relax(six, d, x0, tol=1e-9)
    check_sane(batch)
    assert batch[0].converged, batch[0].message
    x0 = six.initial_positions.copy()
    x0[1] = x0[0]  # a rod of zero length: the projection has no direction to restore
    batch = relax(six, d, x0, tol=1e-9)
    check_sane(batch)


@pytest.mark.parametrize("factor", [1.0, 1.5, 2.0, 10.0, 1e6])
def test_time_steps_at_and_beyond_the_stability_bound(six, factor):
    d = np.random.default_rng(15).uniform(six.d_min, six.d_max, (3, six.n_edges))
    bound = stable_time_step(six)
    batch = relax(six, d, dt=factor * bound, max_iter=20_000)
    check_sane(batch)
    if factor <= 1.0:
        assert batch.converged.all()
    for r in batch:
        if r.converged:
            check_against_reference(six, r.d, r)
    if factor >= 2.0:
        assert not batch.converged.any()
        assert all("diverged" in r.message for r in batch)


@pytest.mark.parametrize("kwargs, message", [
    (dict(d=np.full(24, np.nan)), r"actuation d\[edge .*\] is nan: it must be a finite length"),
    (dict(k_eff=np.full(24, -1.0)), r"stiffness k_eff\[edge .*\] is -1.0 N/m: it must be > 0"),
    (dict(k_eff=np.full(24, np.inf)), r"stiffness k_eff\[edge .*\] is inf N/m: it must be > 0 and finite"),
    (dict(rod_length=0.0), r"rod length 0.0 m \(rod 0\) must be > 0"),
    (dict(dt=-1.0), "time step dt must be a positive"),
    (dict(x0=np.full((12, 3), np.nan)), "start positions x0 contain NaN"),
    (dict(d=np.full(23, 0.25)), r"actuation d has shape \(23,\)"),
    (dict(d=np.full(24, -0.5)), r"rest length must be > 0 \(d > -0.076 m\)"),
])
def test_input_no_physics_can_relax_is_refused_by_name(six, kwargs, message):
    args = dict(d=six.d_neutral, **{k: v for k, v in kwargs.items() if k != "d"})
    if "d" in kwargs:
        args["d"] = kwargs["d"]
    with pytest.raises(TenslabError, match=message):
        relax(six, args.pop("d"), **args)
