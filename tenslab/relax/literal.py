"""A straightforward numpy DR that follows docs/paper.md eqs 3-14 literally, one sample at a time.

It is not what tenslab uses (that is `kernel.py`): it exists to measure what the literal
scheme does and to give the benchmarks a plain-numpy baseline.

With ``project_rods=False`` the rods are held only by eq 13's explicit rod force (written
for two equal point masses: the force that gives the ends the centripetal relative
acceleration |v_k - v_i|^2 / R0). The constraint then holds on accelerations only; every
step's O(dt^2) error accumulates, rods drift by millimetres, and the shape converges to
the equilibrium of a robot with slightly wrong rods. ``project_rods=True`` adds the
correction tenslab's kernel uses: project each rod back to R0 after every step.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .solver import DT_SAFETY, stable_time_step


@dataclasses.dataclass
class LiteralResult:
    positions: np.ndarray
    lengths: np.ndarray
    converged: bool
    iterations: int
    resets: int
    residual: float
    rod_error: float  # largest |rod length - R0| at the end, m


def relax_literal(robot, d, x0=None, *, tol=1e-6, max_iter=20_000, project_rods=False) -> LiteralResult:
    m = robot.node_mass
    dt = DT_SAFETY * float(stable_time_step(robot))
    rest = robot.rest_lengths(np.asarray(d, float))
    k = robot.k_eff
    a, b = robot.edges.T
    ra, rb = robot.rods.T
    r0 = robot.rod_length
    x = np.array(robot.initial_positions if x0 is None else x0, dtype=float)
    v = np.zeros_like(x)
    ke_prev, fresh, resets = 0.0, True, 0

    def forces(x, v):
        """Spring forces (eq 9) plus eq 13's rod forces; returns (total, rod-free residual)."""
        dx = x[b] - x[a]
        length = np.linalg.norm(dx, axis=1)
        t = np.where(length > rest, k * (length - rest) / length, 0.0)
        fs = np.zeros_like(x)
        np.add.at(fs, a, t[:, None] * dx)
        np.add.at(fs, b, -t[:, None] * dx)
        e = x[rb] - x[ra]
        e /= np.linalg.norm(e, axis=1)[:, None]
        vrel2 = np.sum((v[rb] - v[ra]) ** 2, axis=1)
        compression = -0.5 * np.sum((fs[rb] - fs[ra]) * e, axis=1) - m * vrel2 / (2.0 * r0)  # eq 13
        fr = np.zeros_like(x)
        fr[ra] = -compression[:, None] * e  # eqs 12, 14
        fr[rb] = compression[:, None] * e
        static = -0.5 * np.sum((fs[rb] - fs[ra]) * e, axis=1)  # the rod's share at rest
        residual = fs.copy()
        residual[ra] -= static[:, None] * e
        residual[rb] += static[:, None] * e
        return fs + fr, residual

    for it in range(max_iter):
        f, residual = forces(x, v)
        worst = float(np.max(np.linalg.norm(residual, axis=1)))
        if not np.isfinite(worst):
            break
        if worst < tol:
            return _result(robot, x, True, it, resets, worst)
        v = v + (0.5 if fresh else 1.0) * dt / m * f  # eqs 3, 5
        ke = 0.5 * m * float(np.sum(v * v))  # eq 6
        if not fresh and ke < ke_prev:
            v[:] = 0.0
            fresh, ke_prev, resets = True, 0.0, resets + 1
            continue
        x = x + dt * v  # eq 4
        if project_rods:
            mid, e = 0.5 * (x[ra] + x[rb]), x[rb] - x[ra]
            e /= np.linalg.norm(e, axis=1)[:, None]
            x[ra], x[rb] = mid - 0.5 * r0 * e, mid + 0.5 * r0 * e
        fresh, ke_prev = False, ke
    return _result(robot, x, False, max_iter, resets, worst)


def _result(robot, x, converged, it, resets, worst):
    lengths = np.linalg.norm(x[robot.edges[:, 1]] - x[robot.edges[:, 0]], axis=1)
    rods = np.linalg.norm(x[robot.rods[:, 1]] - x[robot.rods[:, 0]], axis=1)
    return LiteralResult(x, lengths, converged, it, resets, worst, float(np.max(np.abs(rods - robot.rod_length))))
