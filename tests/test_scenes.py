"""Scenes: each modelled term switched on explicitly, checked against independent solutions."""

import numpy as np
import pytest

from tenslab.errors import TenslabError
from tenslab.policies import load_policy
from tenslab.relax import relax
from tenslab.relax.reference import relax_reference
from tenslab.relax.scene import Scene, place_on

HALF = Scene(mirror_half=True)
STANDING = Scene(gravity=True, ground=True)


def symmetric_random(robot, rng, n):
    return robot.mirror_symmetric(rng.uniform(robot.d_min, robot.d_max, (n, robot.n_edges)))


def test_half_model_equals_full_solve(twelve):
    d = np.vstack([symmetric_random(twelve, np.random.default_rng(21), 20),
                   load_policy("table4-mgmc-pd").d, load_policy("table4-mgmc-dp").d])
    full = relax(twelve, d, tol=1e-10)
    half = relax(twelve, d, tol=1e-10, scene=HALF)
    assert full.converged.all() and half.converged.all()
    assert np.max(np.abs(full.lengths - half.lengths)) < 1e-9
    assert np.max(half.rod_error) < 1e-12
    # the unfolded shape is exactly mirror-symmetric about x = 0
    x = half.positions
    np.testing.assert_allclose(x[:, twelve.mirror], x * [-1, 1, 1], atol=1e-15)


def test_half_model_refuses_what_it_cannot_model(six, twelve):
    d = twelve.d_neutral.copy()
    d[0] = 0.09  # its mirror edge stays at 12 cm
    with pytest.raises(TenslabError, match="not mirror-symmetric"):
        relax(twelve, d, scene=HALF)
    with pytest.raises(TenslabError, match="start geometry is not symmetric"):
        relax(twelve, twelve.d_neutral, twelve.initial_positions + [0.01, 0, 0], scene=HALF)
    with pytest.raises(TenslabError, match="nodes on its mirror plane"):
        relax(six, six.d_neutral, scene=HALF)


def test_gravity_without_ground_falls_and_is_reported(six):
    r = relax(six, six.d_neutral, scene=Scene(gravity=True))[0]
    assert not r.converged and r.status == "diverged"


def test_ground_alone_changes_nothing(six):
    free = relax(six, load_policy("table1-co").d)[0]
    x0 = place_on(free.positions, six.polygons["closed_triangle"][0])
    on_ground = relax(six, free.d, x0, scene=Scene(ground=True))[0]
    assert on_ground.converged
    np.testing.assert_allclose(on_ground.lengths, free.lengths, atol=1e-9)


@pytest.mark.parametrize("policy", ["neutral-six-rod", "table1-oc"])
def test_standing_under_its_own_weight_matches_constrained_minimisation(six, policy):
    p = load_policy(policy)
    free = relax(six, p.d, tol=1e-10)[0]
    x0 = place_on(free.positions, six.polygons["closed_triangle"][0])
    standing = relax(six, p.d, x0, tol=1e-10, scene=STANDING)[0]
    assert standing.converged, standing.message
    assert standing.positions[:, 2].min() >= 0.0
    ref = relax_reference(six, p.d, x0, scene=STANDING)
    assert ref.converged, ref.message
    assert np.max(np.abs(standing.lengths - ref.lengths)) < 1e-6
    sag = np.max(np.abs(standing.lengths - free.lengths))
    print(f"{policy}: standing on its own weight moves edge lengths by up to {sag * 1000:.1f} mm")
    assert sag > 1e-3  # 2.7 kg on 600 N/m edges: a centimetre, not negligible


def test_place_on_is_rigid_and_puts_the_polygon_on_the_ground(six, twelve):
    for robot, kind in ((six, "open_triangle"), (twelve, "perpendicular_rectangle")):
        shape = relax(robot, robot.d_neutral)[0]
        poly = robot.polygons[kind][0]
        placed = place_on(shape.positions, poly)
        lengths = np.linalg.norm(placed[robot.edges[:, 1]] - placed[robot.edges[:, 0]], axis=1)
        np.testing.assert_allclose(lengths, shape.lengths, atol=1e-12)
        np.testing.assert_allclose(placed[list(poly), 2], 0.0, atol=1e-9)
        assert placed[:, 2].min() > -1e-9
