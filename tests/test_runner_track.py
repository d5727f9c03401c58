"""runner/track.py against an independent rigid roll: the shape turned about the edge it rolls over."""

import numpy as np
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from tenslab.relax import relax
from tenslab.relax.scene import place_on
from tenslab.robots import load_robot
from tenslab.runner.track import Track


def _rolled(world, p, q, nodes):
    """world turned about the floor edge p-q until the first of `nodes` reaches the floor (z = 0)."""
    axis = world[q] - world[p]
    axis /= np.linalg.norm(axis)

    def turned(angle):
        return (world - world[p]) @ Rotation.from_rotvec(angle * axis).as_matrix().T + world[p]

    sign = 1.0 if turned(1e-3)[nodes, 2].min() < world[nodes, 2].min() else -1.0  # towards the floor
    angle = brentq(lambda a: turned(sign * a)[nodes, 2].min(), 1e-6, np.pi - 1e-6)
    return turned(sign * angle)


def test_two_rigid_rolls_are_followed_to_a_micrometre():
    six = load_robot("six-rod")
    x = relax(six, six.d_neutral)[0].positions
    polygons = [tuple(p) for group in six.polygons.values() for p in group]
    track = Track(polygons)
    base = polygons[0]
    assert track.update(base, x)
    world = track.world
    for _ in range(2):  # roll over the first side of the base onto the polygon beyond it
        p, q = base[0], base[1]
        nxt = next(poly for poly in polygons if {p, q} <= set(poly) and set(poly) != set(base))
        expected = _rolled(world, p, q, [n for n in nxt if n not in (p, q)])
        assert track.update(nxt, x)
        np.testing.assert_allclose(track.world, expected, atol=1e-6)
        world, base = expected, nxt
    travelled = np.linalg.norm(world.mean(axis=0)[:2] - place_on(x, polygons[0]).mean(axis=0)[:2])
    assert abs(track.travelled_m - travelled) < 1e-6 and travelled > 0.1
