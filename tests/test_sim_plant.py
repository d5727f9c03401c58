"""The simulated robot on the MuJoCo plant (`sim://six-rod?physics=mujoco`), through real pyserial."""

import numpy as np
from _drivers_support import fresh_sims, sim_url  # noqa: F401 - fixture

from tenslab.drivers import connect
from tenslab.relax import relax
from tenslab.relax.scene import Scene, place_on
from tenslab.sim import hidden_parameters


def test_the_robot_on_the_plant_stands_under_its_weight(six, fresh_sims):  # noqa: F811
    """Its sensors read the hidden-spring robot standing on its base under gravity: the
    solver's standing solve (frictionless floor) within 1.5 mm (friction holds its feet),
    and not the free-floating shape (the relax twin's), which is off by more than 5 mm."""
    with connect(sim_url(physics="mujoco", seed=3, noise=0)) as driver:
        measured = driver.measure().edge_lengths
    hidden = hidden_parameters(six, 3)
    true = six.with_springs(hidden.spring_k, hidden.spring_l0)
    d = six.d_neutral + hidden.d_offset  # power-on: every actuator at its nominal neutral
    free = relax(true, d, tol=1e-9)[0]
    base = six.polygons["closed_triangle"][0]  # the plant twin stands on the robot's first polygon
    standing = relax(true, d, place_on(free.positions, base), scene=Scene(gravity=True, ground=True), tol=1e-9,
                     max_iter=500_000)[0]
    assert standing.converged
    assert np.abs(measured - standing.lengths).max() < 1.5e-3
    assert np.abs(measured - free.lengths).max() > 5e-3
