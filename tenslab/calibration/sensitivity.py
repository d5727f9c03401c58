"""Exact derivatives of a relaxed shape's edge lengths and tensions with respect to each
edge's rest length and ln k, by implicit differentiation of the equilibrium.

At an equilibrium of PAPER.md's model (eq 9 springs, rigid rods) the node forces vanish:
grad U(x; theta) + G(x)^T lambda = 0 with rod constraints g_r(x) = |x_b - x_a| - R_r = 0.
Differentiating with respect to a parameter theta:

    [ K + sum_r lambda_r hess g_r   G^T ] [ dx      ]   [ -d(grad U)/d theta ]
    [ G                             0   ] [ dlambda ] = [  0                 ]

K is the cables' tangent stiffness (axial k n n^T plus geometric T/L (I - n n^T) per taut
edge). The matrix is singular only along rigid motions, which change no length: the
minimum-norm solution (pseudo-inverse) is taken. One factorisation per pose serves every
parameter, so this replaces the finite-difference relax of (parameters x poses) samples.

Standing on the floor (the `standing` scene: gravity and a frictionless ground), the nodes
touching it are held there by one more constraint each, c_i(x) = z_i = 0 with multiplier
mu_i (the floor's push): stationarity is grad U - f_load + G^T lambda + C^T mu = 0. While the
contact set does not change the equilibrium is still a smooth function of theta, and the
same system holds with C's rows beside G's; gravity and the floor are linear in x, so they
add no curvature, only the multipliers change (the rods now carry part of the weight).
What is left singular are the motions the floor allows: sliding and turning about z.

With rod contact (the twelve-rod, relax/scene.py) two overlapping rods are pushed apart by the
solver's penalty spring U = k_c/2 (2r - D)^2, D = |p| the distance between their closest points
p = sum_k w_k x_k (weights 1-s, s, -(1-t), -t on the two rods' ends): its force F = k_c (2r - D)
enters the stationarity (so the rods' multipliers) and its curvature k_c grad D grad D^T -
F hess D the Hessian, hess D with the closest points moving along (s, t re-minimised).
"""

from __future__ import annotations

import numpy as np


def _outer_blocks(n, tension_over_length, axial):
    """Per edge 3x3 stiffness axial n n^T + T/L (I - n n^T), shape [..., 3, 3]."""
    nn = n[..., :, None] * n[..., None, :]
    eye = np.eye(3)
    return axial[..., None, None] * nn + tension_over_length[..., None, None] * (eye - nn)


def _scatter_pairs(matrix, first, second, blocks):
    """Add +blocks on (first, first), (second, second) and -blocks on the cross terms of [B, N, N, 3, 3]."""
    for a, b, sign in ((first, first, 1.0), (second, second, 1.0), (first, second, -1.0), (second, first, -1.0)):
        np.add.at(matrix, (slice(None), a, b), sign * blocks)


def _rod_contact_terms(robot, x, hess, grad):
    """Add the rod contact penalty's force to grad [B, N, 3] and its curvature to hess (module docstring)."""
    from ..relax.scene import closest_points, rod_pairs
    from ..relax.solver import contact_stiffness
    pairs, rods = rod_pairs(robot), robot.rods
    if len(pairs) == 0:
        return
    k_c, gap = contact_stiffness(robot), 2.0 * float(robot.rod_radius)
    ends = np.concatenate([rods[pairs[:, 0]], rods[pairs[:, 1]]], axis=1)  # [P, 4] nodes a0, a1, b0, b1
    a0, b0 = x[:, ends[:, 0]], x[:, ends[:, 2]]
    u, v = x[:, ends[:, 1]] - a0, x[:, ends[:, 3]] - b0
    s, t, p = closest_points(a0, u, b0, v)
    dist = np.linalg.norm(p, axis=-1)
    for b, q in zip(*np.nonzero((dist < gap) & (dist > 0.0))):
        hess_d, n, w = _distance_hessian(p[b, q], dist[b, q], u[b, q], v[b, q], s[b, q], t[b, q])
        force = k_c * (gap - dist[b, q])
        grad_d = (w[:, None] * n).reshape(12)
        block = (k_c * np.outer(grad_d, grad_d) - force * hess_d).reshape(4, 3, 4, 3)
        for kk, node_k in enumerate(ends[q]):
            grad[b, node_k] -= w[kk] * force * n  # the penalty's gradient: minus its force on the node
            for ll, node_l in enumerate(ends[q]):
                hess[b, node_k, node_l] += block[kk, :, ll, :]


def _distance_hessian(p, dist, u, v, s, t):
    """(12x12 Hessian of the segments' distance D(x) = min over s, t of |p(x, s, t)| in the four ends
    a0, a1, b0, b1, the unit normal n, the weights w) at closest points (s, t): the fixed-(s, t)
    curvature minus what moving s, t along with x takes off (for each of s, t strictly inside)."""
    n = p / dist
    proj = np.eye(3) - np.outer(n, n)
    w = np.array([1.0 - s, s, t - 1.0, -t])
    jx = np.kron(w[None, :], np.eye(3))  # dp/dx [3, 12]
    jsig = np.stack([u, -v], axis=1)  # dp/d(s, t) [3, 2]
    mixed = np.zeros((12, 2))  # n . d2p/(dx ds), n . d2p/(dx dt): p = ... + s (a1 - a0) - t (b1 - b0)
    mixed[0:3, 0], mixed[3:6, 0], mixed[6:9, 1], mixed[9:12, 1] = -n, n, n, -n
    d_xx = jx.T @ proj @ jx / dist
    d_xs = jx.T @ proj @ jsig / dist + mixed
    d_ss = jsig.T @ proj @ jsig / dist
    inside = np.array([0.0 < s < 1.0, 0.0 < t < 1.0])
    if inside.any():
        d_xs, d_ss = d_xs[:, inside], d_ss[np.ix_(inside, inside)]
        d_xx = d_xx - d_xs @ np.linalg.pinv(d_ss) @ d_xs.T
    return d_xx, n, w


def sensitivities(robot, positions, k_eff, rest, load=None, contact=None, rod_contact=False):
    """d lengths and d tensions with respect to each edge's rest length and ln k.

    positions [B, N, 3] equilibria; k_eff, rest [B, E] the springs they were relaxed with (rest:
    the slack length, d + l0_sum). load [3]: the force on every node (gravity), contact [B, N]
    bool: the nodes held on the floor (both None: free-floating). rod_contact: the equilibria
    were relaxed with the scene's rod contact.
    Returns (dL_drest, dL_dlogk, dT_drest, dT_dlogk), each [B, E_measured, E_parameter].
    """
    x = np.asarray(positions, float)
    n_pose, n_node, _ = x.shape
    n_edge, n_rod = robot.n_edges, len(robot.rods)
    k = np.broadcast_to(k_eff, (n_pose, n_edge))
    i, j = robot.edges[:, 0], robot.edges[:, 1]
    v = x[:, j] - x[:, i]
    length = np.linalg.norm(v, axis=-1)
    n = v / length[..., None]
    taut = length > rest
    tension = np.where(taut, k * (length - rest), 0.0)
    k_taut = np.where(taut, k, 0.0)

    # Lagrangian Hessian: cables, then each rod's constraint curvature times its force
    hess = np.zeros((n_pose, n_node, n_node, 3, 3))
    _scatter_pairs(hess, i, j, _outer_blocks(n, tension / length, k_taut))
    grad = np.zeros((n_pose, n_node, 3))
    np.add.at(grad, (slice(None), j), tension[..., None] * n)
    np.add.at(grad, (slice(None), i), -tension[..., None] * n)
    if load is not None:
        grad = grad - np.asarray(load, float)  # the load's potential is -f_load . x
    if rod_contact:
        _rod_contact_terms(robot, x, hess, grad)
    ra, rb = robot.rods[:, 0], robot.rods[:, 1]
    e = x[:, rb] - x[:, ra]
    rod_len = np.linalg.norm(e, axis=-1)
    e = e / rod_len[..., None]

    # constraint gradients: the rods (-e at a, +e at b), then the floor at each touching node
    size = 3 * n_node
    rows = np.arange(n_rod)
    n_con = n_rod + (0 if contact is None else n_node)  # a floor row per node, zero where it does not touch
    g = np.zeros((n_pose, n_con, n_node, 3))
    g[:, rows, rb] = e
    g[:, rows, ra] = -e
    if contact is not None:
        g[:, n_rod + np.arange(n_node), np.arange(n_node), 2] = np.asarray(contact, float)
    g = g.reshape(n_pose, n_con, size)
    # multipliers: least squares of the stationarity grad + G^T (lambda, mu) = 0; free-floating,
    # each rod's block is its own (every node on one rod): the projection along the rod
    if contact is None:
        lam = -0.5 * (np.sum(grad[:, rb] * e, -1) - np.sum(grad[:, ra] * e, -1))
    else:
        lam = -(np.linalg.pinv(np.swapaxes(g, 1, 2)) @ grad.reshape(n_pose, size, 1))[:, :n_rod, 0]
    _scatter_pairs(hess, ra, rb, _outer_blocks(e, lam / rod_len, np.zeros_like(lam)))

    kkt = np.zeros((n_pose, size + n_con, size + n_con))
    kkt[:, :size, :size] = hess.transpose(0, 1, 3, 2, 4).reshape(n_pose, size, size)
    kkt[:, size:, :size] = g
    kkt[:, :size, size:] = np.swapaxes(g, 1, 2)

    # right-hand sides -d(grad U)/d theta: rest r_e lowers T_e by k_e, ln k_e raises it by T_e
    rhs = np.zeros((n_pose, n_node, 3, 2 * n_edge))
    cols = np.arange(n_edge)
    for offset, d_tension in ((0, -k_taut), (n_edge, tension)):
        force = d_tension[..., None] * n  # d(grad U at node j)/d theta = dT n, at node i the opposite
        rhs[:, j, :, offset + cols] -= force.transpose(1, 0, 2)
        rhs[:, i, :, offset + cols] += force.transpose(1, 0, 2)
    rhs = np.concatenate([rhs.reshape(n_pose, size, 2 * n_edge), np.zeros((n_pose, n_con, 2 * n_edge))], axis=1)
    dx = (np.linalg.pinv(kkt, rcond=1e-10, hermitian=True) @ rhs)[:, :size].reshape(n_pose, n_node, 3, 2 * n_edge)

    d_len = np.einsum("bec,becp->bep", n, dx[:, j] - dx[:, i])
    d_rest_l, d_logk_l = d_len[..., :n_edge], d_len[..., n_edge:]
    eye = np.eye(n_edge)
    d_rest_t = k_taut[..., None] * (d_rest_l - eye)
    d_logk_t = k_taut[..., None] * d_logk_l + eye * tension[..., None]
    return d_rest_l, d_logk_l, d_rest_t, d_logk_t
