"""An independent reference solver: minimise the potential energy over rigid-rod coordinates.

Nothing is shared with the DR kernel but the robot's data. Each rod is a centre c and a
direction w (any non-zero vector; the rod's unit vector is w/|w|), so rod lengths are exact
by construction. The energy (eq 15, springs convention: sum over edges of
k_eff * max(L - rest, 0)^2 / 2) is minimised with BFGS on its analytic gradient, then
polished with Newton steps on a finite-difference Hessian (pseudo-inverse: rigid motions and
the scale of each w are null directions) until the gradient is at round-off.

At an energy minimum the residual force on every node vanishes, so this is the same
equilibrium the DR looks for, reached by a different road. It is slow (milliseconds to
seconds): use it in tests and benchmarks, not in searches.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class ReferenceResult:
    positions: np.ndarray  # [N, 3]
    lengths: np.ndarray  # [E]
    energy: float  # J, springs convention (with the caller's k)
    gradient: float  # largest |dE/dq| at the end
    converged: bool
    message: str


class Energy:
    def __init__(self, robot, d, k_eff=None, l0_sum=None, rod_length=None):
        self.robot = robot
        k = robot.k_eff if k_eff is None else np.broadcast_to(np.asarray(k_eff, float), (robot.n_edges,))
        # The equilibrium does not change when every k is scaled by one factor: minimise with
        # k / mean(k) so that the gradient tolerances mean the same for 1 N/m and 1e6 N/m.
        self.k = k / np.mean(k)
        self.k_given = k
        l0 = robot.l0_sum if l0_sum is None else np.broadcast_to(np.asarray(l0_sum, float), (robot.n_edges,))
        self.rest = np.asarray(d, float) + l0
        rods = robot.rod_length if rod_length is None else rod_length
        self.half = 0.5 * np.broadcast_to(np.asarray(rods, float), (len(robot.rods),))[:, None]
        self.n_rods = len(robot.rods)

    def positions(self, q):
        c, w = q.reshape(2, self.n_rods, 3)
        u = w / np.linalg.norm(w, axis=1)[:, None]
        x = np.empty((self.robot.n_nodes, 3))
        x[self.robot.rods[:, 0]] = c - self.half * u
        x[self.robot.rods[:, 1]] = c + self.half * u
        return x

    def __call__(self, q):
        """Energy and its gradient with respect to q = (centres, directions)."""
        robot = self.robot
        c, w = q.reshape(2, self.n_rods, 3)
        norm = np.linalg.norm(w, axis=1)
        u = w / norm[:, None]
        x = self.positions(q)
        a, b = robot.edges.T
        dx = x[b] - x[a]
        length = np.linalg.norm(dx, axis=1)
        stretch = np.maximum(length - self.rest, 0.0)
        energy = 0.5 * np.sum(self.k * stretch ** 2)
        f = (self.k * stretch / np.where(length > 0, length, 1.0))[:, None] * dx  # dE/dx_b
        gx = np.zeros_like(x)
        np.add.at(gx, b, f)
        np.add.at(gx, a, -f)
        g_lo, g_hi = gx[robot.rods[:, 0]], gx[robot.rods[:, 1]]
        gc = g_lo + g_hi
        gu = self.half * (g_hi - g_lo)
        gw = (gu - np.sum(gu * u, axis=1)[:, None] * u) / norm[:, None]  # through u = w/|w|
        return energy, np.concatenate([gc.ravel(), gw.ravel()])


def _rod_coordinates(robot, x):
    lo, hi = x[robot.rods[:, 0]], x[robot.rods[:, 1]]
    w = hi - lo
    w = w / np.linalg.norm(w, axis=1)[:, None]
    return np.concatenate([(0.5 * (lo + hi)).ravel(), w.ravel()])


def relax_reference(robot, d, x0=None, *, k_eff=None, l0_sum=None, rod_length=None, gtol=1e-11,
                    newton_steps=8, scene=None) -> ReferenceResult:
    """Equilibrium for actuation d [n_edges] by energy minimisation, from x0 (default initial).

    With a scene that has gravity and ground (tenslab.relax.scene), the weight's potential
    energy is added and z >= 0 at every node is an inequality constraint (SLSQP).
    """
    fun = Energy(robot, d, k_eff, l0_sum, rod_length)
    q = _rod_coordinates(robot, robot.initial_positions if x0 is None else np.asarray(x0, float))
    if scene is not None and (scene.gravity or scene.ground):
        return _with_ground(robot, fun, q, scene)
    from scipy.optimize import minimize  # here, not at import: stability.py uses this module on every solve
    result = minimize(fun, q, jac=True, method="BFGS", options={"gtol": gtol, "maxiter": 20_000})
    q = result.x
    q = _newton_polish(fun, q, newton_steps, gtol)
    energy, grad = fun(q)
    worst = float(np.max(np.abs(grad)))
    x = fun.positions(q)
    lengths = np.linalg.norm(x[robot.edges[:, 1]] - x[robot.edges[:, 0]], axis=1)
    converged = worst < 1e-8
    message = (f"energy minimum: largest gradient {worst:.1e} (BFGS: {result.message.strip()})" if converged
               else f"not converged: largest gradient {worst:.1e} after BFGS and Newton polish")
    return ReferenceResult(x, lengths, float(energy * np.mean(fun.k_given)), worst, converged, message)


def _newton_polish(fun, q, steps, gtol):
    """Newton on a central-difference Hessian of the analytic gradient (pinv for null modes)."""
    for _ in range(steps):
        e0, g = fun(q)
        if np.max(np.abs(g)) < gtol * 1e-2:
            break
        hess = hessian(fun, q)
        step = -np.linalg.pinv(hess, rcond=1e-10, hermitian=True) @ g
        trial = q + step
        if fun(trial)[0] > e0 + 1e-12:  # a saddle or slack kink: keep the BFGS point
            break
        q = trial
    return q


def hessian(fun, q, h=1e-6):
    """Symmetric central-difference Hessian of `fun`'s analytic gradient."""
    eye = np.eye(len(q))
    hess = np.array([(fun(q + h * eye[i])[1] - fun(q - h * eye[i])[1]) / (2 * h) for i in range(len(q))])
    return 0.5 * (hess + hess.T)


def _with_ground(robot, fun, q, scene):
    """Spring energy + m g z (with gravity) subject to z >= 0 (with ground), by SLSQP."""
    from scipy.optimize import minimize as _minimize

    from .scene import GRAVITY

    weight = robot.node_mass * GRAVITY / np.mean(fun.k_given) if scene.gravity else 0.0  # k was scaled

    def total(q):
        e, g = fun(q)
        x, jac = _z_and_jacobian(fun, q)
        return e + weight * x.sum(), g + weight * jac.sum(axis=0)

    constraints = [{"type": "ineq", "fun": lambda q: _z_and_jacobian(fun, q)[0],
                    "jac": lambda q: _z_and_jacobian(fun, q)[1]}] if scene.ground else []
    result = _minimize(total, q, jac=True, method="SLSQP", constraints=constraints,
                       options={"ftol": 1e-16, "maxiter": 5000})
    x = fun.positions(result.x)
    lengths = np.linalg.norm(x[robot.edges[:, 1]] - x[robot.edges[:, 0]], axis=1)
    energy, _ = total(result.x)
    return ReferenceResult(x, lengths, float(energy * np.mean(fun.k_given)), float("nan"), bool(result.success),
                           f"SLSQP: {result.message}")


def _z_and_jacobian(fun, q):
    """Heights of every node and their gradients with respect to q."""
    robot, n_rods = fun.robot, fun.n_rods
    c, w = q.reshape(2, n_rods, 3)
    norm = np.linalg.norm(w, axis=1)
    u = w / norm[:, None]
    half = fun.half[:, 0]
    z = np.empty(robot.n_nodes)
    jac = np.zeros((robot.n_nodes, len(q)))
    du_z = (np.eye(3)[2][None, :] - u[:, 2:3] * u) / norm[:, None]  # d u_z / d w
    for r, (a, b) in enumerate(robot.rods):
        for node, sign in ((a, -1.0), (b, 1.0)):
            z[node] = c[r, 2] + sign * half[r] * u[r, 2]
            jac[node, 3 * r + 2] = 1.0
            jac[node, 3 * n_rods + 3 * r: 3 * n_rods + 3 * r + 3] = sign * half[r] * du_z[r]
    return z, jac
