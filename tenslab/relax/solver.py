"""`relax`: form-finding of a robot for a batch of actuation vectors (PAPER.md eqs 3-14).

    >>> batch = relax(robot, d)          # d: [n_edges] or [batch, n_edges], metres
    >>> batch.converged, batch.lengths   # arrays over the batch
    >>> batch[0].message                 # one sample as a RelaxResult

Pure numerics: no I/O. The compiled kernel is in `kernel.py`.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from . import kernel
from .kernel import CONVERGED, DIVERGED, MAX_ITER, NOT_FINITE

DEFAULT_TOL = 1e-6  # N, largest residual force on any node
DEFAULT_MAX_ITER = 20_000
DT_SAFETY = 0.9  # fraction of the stability bound used by the automatic time step

STATUS_NAMES = {CONVERGED: "converged", MAX_ITER: "max_iter", DIVERGED: "diverged", NOT_FINITE: "not_finite"}


def stable_time_step(robot, k_eff=None, mass=None) -> float:
    """Upper bound on a stable explicit time step: 2 / omega_max.

    Each taut edge's stiffness matrix has norm <= k_eff (axial k_eff, transverse T/L < k_eff),
    so by Gershgorin omega_max^2 <= max_i 2 * sum_{e at i} k_eff / m. The rods are
    constraints and only lower the spectrum (interlacing), so the bound holds for the
    constrained system too.
    """
    k_eff = robot.k_eff if k_eff is None else np.asarray(k_eff, float)
    mass = robot.node_mass if mass is None else mass
    k_eff = np.broadcast_to(k_eff, k_eff.shape[:-1] + (robot.n_edges,))
    node_k = np.zeros(k_eff.shape[:-1] + (robot.n_nodes,))
    for col in (0, 1):
        np.add.at(node_k.T, robot.edges[:, col], np.moveaxis(k_eff, -1, 0))
    omega2 = 2.0 * node_k.max(axis=-1) / mass
    return 2.0 / np.sqrt(omega2)


@dataclasses.dataclass
class RelaxBatch:
    """Results over a batch; index it for a per-sample `RelaxResult`. SI units."""

    robot: object
    d: np.ndarray  # [B, E] actuation
    positions: np.ndarray  # [B, N, 3]
    lengths: np.ndarray  # [B, E] node-to-node edge lengths
    spring_lengths: np.ndarray  # [B, E] length of each spring of the edge (eqs 10, 11)
    tensions: np.ndarray  # [B, E]
    slack: np.ndarray  # [B, E] bool
    energy_springs: np.ndarray  # [B] eq 15 over every physical spring
    energy_paper_edge: np.ndarray  # [B] eq 15 on the whole edge length, one member per edge
    status: np.ndarray  # [B] kernel status codes
    iterations: np.ndarray
    resets: np.ndarray  # kinetic-energy resets
    residual: np.ndarray  # [B] final largest residual force, N
    rod_error: np.ndarray  # [B] largest |rod length - nominal|, m
    dt: np.ndarray  # [B] time step used, s
    dt_bound: np.ndarray  # [B] stability bound, s
    tol: float
    max_iter: int
    seconds: float  # wall time of the whole batch

    def __len__(self) -> int:
        return len(self.d)

    def __getitem__(self, i: int) -> "RelaxResult":
        return RelaxResult(self, int(i))

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    @property
    def converged(self) -> np.ndarray:
        return self.status == CONVERGED

    @property
    def n_slack(self) -> np.ndarray:
        return self.slack.sum(axis=1)

    def message(self, i: int) -> str:
        s, it, nr, res = self.status[i], self.iterations[i], self.resets[i], self.residual[i]
        if s == CONVERGED:
            text = (f"converged: largest residual force {res:.2e} N < tol {self.tol:.1e} N after {it} "
                    f"iterations ({nr} kinetic-energy resets)")
            n_slack = int(self.slack[i].sum())
            if n_slack == self.slack.shape[1]:
                text += "; every spring is slack: the equilibrium is not unique (any shape with slack springs)"
            elif n_slack:
                text += f"; {n_slack} of {self.slack.shape[1]} springs slack"
            return text
        if s == MAX_ITER:
            return (f"not converged: iteration budget of {self.max_iter} used up with largest residual "
                    f"force {res:.2e} N > tol {self.tol:.1e} N (raise max_iter or tol)")
        why = "a node ran away" if s == DIVERGED else "positions became NaN or infinite"
        return (f"diverged: {why} after {it} iterations (time step {self.dt[i]:.3g} s, stability bound "
                f"{self.dt_bound[i]:.3g} s); the start geometry is returned, not a shape")


class RelaxResult:
    """One sample of a RelaxBatch, in the spirit of scipy's OptimizeResult."""

    _ARRAYS = ("d", "positions", "lengths", "spring_lengths", "tensions", "slack", "energy_springs",
               "energy_paper_edge", "iterations", "resets", "residual", "rod_error", "dt", "dt_bound")

    def __init__(self, batch: RelaxBatch, i: int):
        self._batch, self._i = batch, i
        for name in self._ARRAYS:
            setattr(self, name, getattr(batch, name)[i])
        self.converged = bool(batch.status[i] == CONVERGED)
        self.status = STATUS_NAMES[int(batch.status[i])]
        self.message = batch.message(i)
        self.n_slack = int(self.slack.sum())

    @property
    def unique(self) -> bool:
        """Is the equilibrium unique up to rigid motion? (tangent stiffness, see stability.py)"""
        from .stability import is_unique
        return is_unique(self._batch.robot, self.positions, self.d)

    def __repr__(self) -> str:
        return f"<RelaxResult {self.status}: {self.message}>"


def relax(robot, d, x0=None, *, tol: float = DEFAULT_TOL, max_iter: int = DEFAULT_MAX_ITER,
          dt: float | np.ndarray | None = None, k_eff=None, l0_sum=None, rod_length=None) -> RelaxBatch:
    """Relax `robot` for actuation `d` ([n_edges] or [batch, n_edges], m).

    x0: start positions [n_nodes, 3] or [batch, n_nodes, 3] (default: the robot's initial
    geometry; a previous equilibrium starts faster). dt: time step in s (default:
    DT_SAFETY x the stability bound). k_eff, l0_sum: per-edge effective stiffness and summed
    rest length overriding the robot's springs, broadcastable to [batch, n_edges].
    rod_length: per-rod lengths overriding the robot's (broadcastable to [n_rods]).
    """
    d = np.atleast_2d(np.asarray(d, dtype=np.float64))
    n_batch, n_edges = d.shape
    if n_edges != robot.n_edges:
        raise ValueError(f"actuation has {n_edges} entries per sample, robot {robot.name!r} has {robot.n_edges} edges")
    k = np.ascontiguousarray(np.broadcast_to(robot.k_eff if k_eff is None else np.asarray(k_eff, float), d.shape))
    l0 = np.broadcast_to(robot.l0_sum if l0_sum is None else np.asarray(l0_sum, float), d.shape)
    rest = np.ascontiguousarray(d + l0)
    rods_len = np.ascontiguousarray(np.broadcast_to(
        robot.rod_length if rod_length is None else np.asarray(rod_length, float), (len(robot.rods),)))
    start = robot.initial_positions if x0 is None else np.asarray(x0, dtype=np.float64)
    x = np.array(np.broadcast_to(start, (n_batch, robot.n_nodes, 3)), dtype=np.float64, order="C")
    x_start = x.copy()
    bound = np.broadcast_to(stable_time_step(robot, k), (n_batch,)).astype(float)
    step = DT_SAFETY * bound if dt is None else np.broadcast_to(np.asarray(dt, float), (n_batch,)).copy()
    blowup = 100.0 * float(np.max(rods_len))

    status = np.empty(n_batch, np.int64)
    iterations = np.empty(n_batch, np.int64)
    resets = np.empty(n_batch, np.int64)
    residual = np.empty(n_batch, np.float64)
    t0 = time.perf_counter()
    kernel.relax_many(x, robot.rods, robot.edges, k, rest, rods_len, robot.node_mass, step,
                      float(tol), int(max_iter), blowup, status, iterations, resets, residual)
    seconds = time.perf_counter() - t0

    bad = (status == DIVERGED) | (status == NOT_FINITE)
    x[bad] = x_start[bad]  # never hand out a blown-up shape
    return _measure(robot, d, x, k, rest, rods_len, status, iterations, resets, residual,
                    step, bound, tol, max_iter, seconds)


def _measure(robot, d, x, k, rest, rods_len, status, iterations, resets, residual, step, bound,
             tol, max_iter, seconds) -> RelaxBatch:
    """Edge lengths, tensions and energies of relaxed positions (vectorised over the batch)."""
    a, b = robot.edges[:, 0], robot.edges[:, 1]
    lengths = np.linalg.norm(x[:, b] - x[:, a], axis=-1)
    stretch = lengths - rest
    slack = stretch <= 0.0
    tensions = np.where(slack, 0.0, k * stretch)
    rods = np.linalg.norm(x[:, robot.rods[:, 1]] - x[:, robot.rods[:, 0]], axis=-1)
    k_member = robot.spring_k.mean(axis=1)  # paper convention: one member of the spring's k ...
    l0_member = robot.spring_l0.mean(axis=1)  # ... and l0 spanning the whole edge
    return RelaxBatch(
        robot=robot, d=d, positions=x, lengths=lengths,
        spring_lengths=(lengths - d) / robot.springs_per_edge,
        tensions=tensions, slack=slack,
        energy_springs=np.sum(tensions ** 2 / (2.0 * k), axis=1),  # = sum_s k_s (l_s - l0_s)^2 / 2
        energy_paper_edge=np.sum(0.5 * k_member * (lengths - l0_member) ** 2, axis=1),
        status=status, iterations=iterations, resets=resets, residual=residual,
        rod_error=np.max(np.abs(rods - rods_len), axis=1),
        dt=step, dt_bound=bound, tol=float(tol), max_iter=int(max_iter), seconds=seconds)
