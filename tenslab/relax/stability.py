"""Is an equilibrium unique? The tangent stiffness on the rigid-rod manifold says.

In rod coordinates (reference.py: a centre and a direction vector per rod) the Hessian of
the energy always has 6 + n_rods null directions: the rigid motions and the free length of
each direction vector. A further null direction is a mechanism (a zero-stiffness mode, e.g.
every spring slack, as the twelve-rod with 16 cm strings): the structure can move without
changing its energy, so its equilibrium is not unique.
"""

from __future__ import annotations

import numpy as np

from .reference import Energy, _rod_coordinates, hessian

RELATIVE_ZERO = 1e-7  # eigenvalues below this fraction of the largest count as zero


def mechanism_count(robot, positions, d, k_eff=None, l0_sum=None, rod_length=None) -> int:
    """Zero-stiffness modes beyond rigid motions at `positions` for actuation `d`."""
    fun = Energy(robot, d, k_eff, l0_sum, rod_length)
    eig = np.linalg.eigvalsh(hessian(fun, _rod_coordinates(robot, positions)))
    scale = np.max(np.abs(eig))
    if scale == 0.0:
        return len(eig) - 6 - len(robot.rods)
    return int(np.sum(np.abs(eig) < RELATIVE_ZERO * scale)) - 6 - len(robot.rods)


def is_unique(robot, positions, d, k_eff=None, l0_sum=None, rod_length=None) -> bool:
    return mechanism_count(robot, positions, d, k_eff, l0_sum, rod_length) <= 0
