"""The anchor for the batched kernel: a minimal lane-SIMD numba DR written for the comparison.

Free-floating form-finding only (no ground, gravity or half-model), no divergence checks,
nothing but docs/paper.md's kinetic-damping DR with projected rods (the scheme of
tenslab/relax/kernel.py): 64 samples per chunk with the sample index innermost, `prange`
over the chunks, the lane count a run-time trip count so LLVM vectorises every loop over
lanes. It is what the machine can do for this scheme; `benchmarks/issue13.py` prints
tenslab's batch beside it, and checks both give the same shapes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

CHUNK = 64
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}


@njit(cache=True, fastmath=FAST)
def _forces(X, F, edges, K, REST, n_lanes):
    F[:] = 0.0
    for e in range(edges.shape[0]):
        i, j = edges[e, 0], edges[e, 1]
        for l in range(n_lanes):
            dx, dy, dz = X[0, j, l] - X[0, i, l], X[1, j, l] - X[1, i, l], X[2, j, l] - X[2, i, l]
            length = math.sqrt(dx * dx + dy * dy + dz * dz)
            t = K[e, l] * (length - REST[e, l]) / length if length > REST[e, l] else 0.0
            F[0, i, l] += t * dx
            F[1, i, l] += t * dy
            F[2, i, l] += t * dz
            F[0, j, l] -= t * dx
            F[1, j, l] -= t * dy
            F[2, j, l] -= t * dz


@njit(cache=True, fastmath=FAST)
def _rod_axes(X, U, rods, n_lanes):
    for r in range(rods.shape[0]):
        a, b = rods[r, 0], rods[r, 1]
        for l in range(n_lanes):
            ux, uy, uz = X[0, b, l] - X[0, a, l], X[1, b, l] - X[1, a, l], X[2, b, l] - X[2, a, l]
            inv = 1.0 / math.sqrt(ux * ux + uy * uy + uz * uz)
            U[0, r, l], U[1, r, l], U[2, r, l] = ux * inv, uy * inv, uz * inv


@njit(cache=True, fastmath=FAST)
def _remove_axial(F, U, rods, n_lanes):
    for r in range(rods.shape[0]):
        a, b = rods[r, 0], rods[r, 1]
        for l in range(n_lanes):
            lam = 0.5 * ((F[0, b, l] - F[0, a, l]) * U[0, r, l] + (F[1, b, l] - F[1, a, l]) * U[1, r, l]
                         + (F[2, b, l] - F[2, a, l]) * U[2, r, l])
            for c in range(3):
                F[c, a, l] += lam * U[c, r, l]
                F[c, b, l] -= lam * U[c, r, l]


@njit(cache=True, fastmath=FAST)
def _project(X, rods, rod_length, n_lanes):
    for r in range(rods.shape[0]):
        a, b = rods[r, 0], rods[r, 1]
        for l in range(n_lanes):
            ux, uy, uz = X[0, b, l] - X[0, a, l], X[1, b, l] - X[1, a, l], X[2, b, l] - X[2, a, l]
            norm = math.sqrt(ux * ux + uy * uy + uz * uz)
            s = 0.5 * (norm - rod_length[r]) / norm
            X[0, a, l] += s * ux
            X[1, a, l] += s * uy
            X[2, a, l] += s * uz
            X[0, b, l] -= s * ux
            X[1, b, l] -= s * uy
            X[2, b, l] -= s * uz


@njit(cache=True, fastmath=FAST)
def _chunk(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, iterations, lo, n_lanes):
    n, n_edges = x.shape[1], edges.shape[0]
    X = np.empty((3, n, CHUNK))
    V = np.zeros((3, n, CHUNK))
    F = np.empty((3, n, CHUNK))
    U = np.empty((3, rods.shape[0], CHUNK))
    K = np.empty((n_edges, CHUNK))
    REST = np.empty((n_edges, CHUNK))
    for l in range(n_lanes):
        X[:, :, l] = x[lo + l].T
        K[:, l] = k[lo + l]
        REST[:, l] = rest[lo + l]
    live = np.ones(CHUNK)
    fresh = np.ones(CHUNK)
    ke1, ke2, ke = np.zeros(CHUNK), np.zeros(CHUNK), np.zeros(CHUNK)
    cv, cf, keep, h, f2 = np.zeros(CHUNK), np.zeros(CHUNK), np.zeros(CHUNK), np.zeros(CHUNK), np.zeros(CHUNK)
    its = np.full(CHUNK, max_iter)
    _project(X, rods, rod_length, n_lanes)
    _forces(X, F, edges, K, REST, n_lanes)
    _rod_axes(X, U, rods, n_lanes)
    _remove_axial(F, U, rods, n_lanes)
    for it in range(max_iter):
        f2[:] = 0.0
        for i in range(n):
            for l in range(n_lanes):
                f2[l] = max(f2[l], F[0, i, l] ** 2 + F[1, i, l] ** 2 + F[2, i, l] ** 2)
        left = 0
        for l in range(n_lanes):
            if live[l] == 1.0 and f2[l] < tol * tol:
                live[l], its[l] = 0.0, it
            left += live[l] == 1.0
            h[l] = live[l] * step_factor(fresh[l]) * dt[lo + l] / mass
        if left == 0:
            break
        for c in range(3):
            for i in range(n):
                for l in range(n_lanes):
                    V[c, i, l] += h[l] * F[c, i, l]
        _remove_axial(V, U, rods, n_lanes)
        ke[:] = 0.0
        for c in range(3):
            for i in range(n):
                for l in range(n_lanes):
                    ke[l] += 0.5 * mass * V[c, i, l] ** 2
        for l in range(n_lanes):
            if live[l] == 0.0:
                cv[l], cf[l], keep[l] = 0.0, 0.0, 1.0
            elif fresh[l] == 0.0 and ke[l] < ke1[l]:  # peak passed: Barnes' correction, restart
                denom = ke2[l] - 2.0 * ke1[l] + ke[l]
                s = 0.5 * (ke2[l] - ke[l]) / denom if denom < 0.0 else 0.0
                back = dt[lo + l] * min(max(0.5 - s, 0.0), 1.0)
                cv[l], cf[l], keep[l] = -back, back * h[l], 0.0
                fresh[l], ke1[l], ke2[l] = 1.0, 0.0, 0.0
            else:
                cv[l], cf[l], keep[l] = dt[lo + l], 0.0, 1.0
                fresh[l], ke2[l], ke1[l] = 0.0, ke1[l], ke[l]
        for c in range(3):
            for i in range(n):
                for l in range(n_lanes):
                    X[c, i, l] += cv[l] * V[c, i, l] + cf[l] * F[c, i, l]
                    V[c, i, l] *= keep[l]
        _project(X, rods, rod_length, n_lanes)
        _forces(X, F, edges, K, REST, n_lanes)
        _rod_axes(X, U, rods, n_lanes)
        _remove_axial(F, U, rods, n_lanes)
    for l in range(n_lanes):
        x[lo + l] = X[:, :, l].T
        iterations[lo + l] = its[l]


@njit(cache=True, inline="always")
def step_factor(fresh):
    return 0.5 if fresh == 1.0 else 1.0


@njit(cache=True, parallel=True, fastmath=FAST)
def anchor_batch(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, iterations):
    """Relax x [B, N, 3] in place; rods [R, 2], edges [E, 2], k and rest [B, E], dt [B]."""
    n_batch = x.shape[0]
    for c in prange((n_batch + CHUNK - 1) // CHUNK):
        lo = c * CHUNK
        _chunk(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, iterations, lo,
               min(CHUNK, n_batch - lo))


def anchor_relax(robot, d, tol, max_iter=20_000, dt=None):
    """(positions [B, N, 3], iterations [B]) for actuation d [B, E] of a free-floating robot."""
    from tenslab.relax import stable_time_step
    d = np.atleast_2d(np.asarray(d, float))
    k = np.ascontiguousarray(np.broadcast_to(robot.k_eff, d.shape))
    rest = np.ascontiguousarray(d + robot.l0_sum)
    dt = 0.9 * stable_time_step(robot, k) if dt is None else dt
    x = np.ascontiguousarray(np.broadcast_to(robot.initial_positions, (len(d), robot.n_nodes, 3)))
    iterations = np.empty(len(d), np.int64)
    rod_length = np.ascontiguousarray(np.broadcast_to(robot.rod_length, (len(robot.rods),)), float)
    anchor_batch(x, np.ascontiguousarray(robot.rods), np.ascontiguousarray(robot.edges), k, rest, rod_length,
                 robot.node_mass, dt, tol, max_iter, iterations)
    return x, iterations
