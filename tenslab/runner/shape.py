"""Shapes for display: a shape that fits measured edge lengths, alignment, placing on the ground.

The firmware measures edge lengths, not node positions. To overlay "measured" on
"predicted" in 3D the dashboard fits node positions to the measured lengths and the known
rod lengths by least squares, starting from the prediction (a six-rod's 24 cables and 6
rods fix its 30 shape coordinates; a twelve-rod keeps the prediction's where lengths leave
freedom). Only drawing uses these shapes; errors are always computed on lengths.
"""

from __future__ import annotations

import numpy as np

ROD_WEIGHT = 100.0  # rods are rigid: their length residuals count 100x an edge's


def fit_to_lengths(robot, lengths, x0) -> np.ndarray:
    """Node positions [N, 3] whose edge lengths match `lengths` (NaN: unmeasured), near x0."""
    from scipy.optimize import least_squares
    lengths = np.asarray(lengths, dtype=float)
    measured = np.isfinite(lengths)
    edges, rods = robot.edges[measured], robot.rods
    target = lengths[measured]
    rod_length = np.linalg.norm(x0[rods[:, 1]] - x0[rods[:, 0]], axis=1)

    pairs = np.concatenate([edges, rods])
    weight = np.concatenate([np.ones(len(edges)), np.full(len(rods), ROD_WEIGHT)])
    wanted = np.concatenate([target, rod_length])
    rows = np.arange(len(pairs))

    def residuals(flat):
        x = flat.reshape(-1, 3)
        return weight * (np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1) - wanted)

    def jacobian(flat):  # d|x_b - x_a|/dx_b = unit vector a->b, and minus that for x_a
        x = flat.reshape(-1, 3)
        v = x[pairs[:, 1]] - x[pairs[:, 0]]
        u = weight[:, None] * v / np.linalg.norm(v, axis=1)[:, None]
        jac = np.zeros((len(pairs), x.shape[0], 3))
        jac[rows, pairs[:, 1]] = u
        jac[rows, pairs[:, 0]] = -u
        return jac.reshape(len(pairs), -1)

    # trf: fewer residuals than coordinates (the 6 rigid motions are free), which lm refuses
    fit = least_squares(residuals, np.asarray(x0, dtype=float).ravel(), jac=jacobian, method="trf",
                        xtol=1e-12, ftol=1e-12)
    return align(fit.x.reshape(-1, 3), x0)


def align(x, reference) -> np.ndarray:
    """x moved rigidly (Kabsch: rotation + translation, no reflection) onto reference."""
    x, reference = np.asarray(x, dtype=float), np.asarray(reference, dtype=float)
    cx, cr = x.mean(axis=0), reference.mean(axis=0)
    u, _, vt = np.linalg.svd((x - cx).T @ (reference - cr))
    flip = np.sign(np.linalg.det(u @ vt))
    rotation = u @ np.diag([1.0, 1.0, flip]) @ vt
    return (x - cx) @ rotation + cr
