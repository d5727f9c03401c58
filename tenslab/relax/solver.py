"""`relax`: form-finding of a robot for a batch of actuation vectors (PAPER.md eqs 3-14).

    >>> batch = relax(robot, d)          # d: [n_edges] or [batch, n_edges], metres
    >>> batch.converged, batch.lengths   # arrays over the batch
    >>> batch[0].message                 # one sample as a RelaxResult

Pure numerics: no I/O (but one line on stderr when the kernel must first be compiled). The compiled
kernel is in `kernel.py`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import threading
import time
import typing

import numba
import numpy as np

from ..errors import InvalidValue
from . import kernel
from .kernel import CONVERGED, DIVERGED, MAX_ITER, NOT_FINITE
from .options import DEFAULT_MAX_ITER, DEFAULT_TOL, SolverOptions  # noqa: F401 (re-exported: physics/statics.py)
from .scene import CONTACT_K_PER_K_EFF, FORM_FINDING, GRAVITY, Scene, check_mirror_symmetric, rod_pairs, tables, unfold

DT_SAFETY = 0.9  # fraction of the stability bound used by the automatic time step

STATUS_NAMES = {CONVERGED: "converged", MAX_ITER: "max_iter", DIVERGED: "diverged", NOT_FINITE: "not_finite"}


def stable_time_step(robot, k_eff=None, mass=None, extra_k: float = 0.0) -> float:
    """Upper bound on a stable explicit time step: 2 / omega_max.

    Each taut edge's stiffness matrix has norm <= k_eff (axial k_eff, transverse T/L < k_eff),
    so by Gershgorin omega_max^2 <= max_i 2 * sum_{e at i} k_eff / m. The rods are
    constraints and only lower the spectrum (interlacing), so the bound holds for the
    constrained system too. extra_k: stiffness (N/m) added at every node (rod contact's).
    """
    k_eff = robot.k_eff if k_eff is None else np.asarray(k_eff, float)
    mass = robot.node_mass if mass is None else mass
    node_k = k_eff @ _incidence(robot) + extra_k  # [..., n_nodes]: sum of k_eff over each node's edges
    omega2 = 2.0 * node_k.max(axis=-1) / mass
    return 2.0 / np.sqrt(omega2)


@functools.lru_cache(maxsize=64)
def _incidence(robot) -> np.ndarray:
    """[n_edges, n_nodes] matrix with a 1 at both ends of every edge, read-only.

    Cached per robot object (robots are frozen and hash by identity; the cache holds the robot,
    so its key cannot be reused by another robot, as an id() key could once the first is freed).
    """
    m = np.zeros((robot.n_edges, robot.n_nodes))
    m[np.arange(robot.n_edges), robot.edges[:, 0]] = 1.0
    m[np.arange(robot.n_edges), robot.edges[:, 1]] = 1.0
    m.flags.writeable = False
    return m


@dataclasses.dataclass
class RelaxBatch:
    """Results over a batch; index it for a per-sample `RelaxResult`. SI units.

    What a search does not need (lengths, tensions, energies, ...) is computed on first use.
    A batch is a value: relax() hands it copies of what the caller passed (a caller reusing
    its `d` or `k_eff` buffer cannot change a result), and every array it keeps, or derives,
    is read-only.
    """

    robot: object
    d: np.ndarray  # [B, E] actuation
    positions: np.ndarray  # [B, N, 3]
    k_eff: np.ndarray  # [B, E] effective edge stiffness used
    rest: np.ndarray  # [B, E] slack length of each edge (d + sum of l0)
    rod_lengths: np.ndarray  # [n_rods] exact rod lengths used
    status: np.ndarray  # [B] kernel status codes
    iterations: np.ndarray
    resets: np.ndarray  # kinetic-energy resets
    residual: np.ndarray  # [B] final largest residual force, N
    dt: np.ndarray  # [B] time step used, s
    dt_bound: np.ndarray  # [B] stability bound, s
    tol: float
    max_iter: int
    seconds: float  # wall time of the whole batch
    scene: Scene = FORM_FINDING

    def __post_init__(self):
        # relax() hands over its own arrays already read-only; another maker's (the plant's
        # statics, select) are kept as read-only views
        for name in _KEPT_ARRAYS:
            value = getattr(self, name)
            if isinstance(value, np.ndarray) and value.flags.writeable:
                value = value.view()
                value.setflags(write=False)
                setattr(self, name, value)

    @functools.cached_property
    def lengths(self) -> np.ndarray:
        """[B, E] node-to-node edge lengths."""
        edges = self.robot.edges
        return _frozen(np.linalg.norm(self.positions[:, edges[:, 1]] - self.positions[:, edges[:, 0]], axis=-1))

    @functools.cached_property
    def slack(self) -> np.ndarray:
        return _frozen(self.lengths <= self.rest)

    @functools.cached_property
    def tensions(self) -> np.ndarray:
        return _frozen(np.where(self.slack, 0.0, self.k_eff * (self.lengths - self.rest)))

    @functools.cached_property
    def spring_lengths(self) -> np.ndarray:
        """Length of each spring of an edge: (L - d)/2 on the six-rod (eq 10), L - d on the twelve-rod (eq 11)."""
        return _frozen((self.lengths - self.d) / self.robot.springs_per_edge)

    @functools.cached_property
    def energy_springs(self) -> np.ndarray:
        """[B] eq 15 over every physical spring: sum_s k_s (l_s - l0_s)^2 / 2 = T^2 / (2 k_eff) per edge."""
        return _frozen(np.sum(self.tensions ** 2 / (2.0 * self.k_eff), axis=1))

    @functools.cached_property
    def energy_paper_edge(self) -> np.ndarray:
        """[B] eq 15 on the whole edge length with one spring's k and l0 (the paper's printed energies)."""
        k_member = self.robot.spring_k.mean(axis=1)
        l0_member = self.robot.spring_l0.mean(axis=1)
        return _frozen(np.sum(0.5 * k_member * (self.lengths - l0_member) ** 2, axis=1))

    @functools.cached_property
    def rod_error(self) -> np.ndarray:
        """[B] largest |rod length - nominal|, m."""
        rods = self.robot.rods
        length = np.linalg.norm(self.positions[:, rods[:, 1]] - self.positions[:, rods[:, 0]], axis=-1)
        return _frozen(np.max(np.abs(length - self.rod_lengths), axis=1))

    @property
    def success(self) -> np.ndarray:
        """[B] scipy's OptimizeResult name for `converged`."""
        return self.converged

    @property
    def nit(self) -> np.ndarray:
        """[B] scipy's OptimizeResult name for `iterations`."""
        return self.iterations

    def __len__(self) -> int:
        return len(self.d)

    def select(self, index) -> "RelaxBatch":
        """The samples at `index` (an int, slice or index array) as a batch of their own."""
        index = [index] if isinstance(index, (int, np.integer)) else index
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for name in self._PER_SAMPLE:
            fields[name] = fields[name][index]
        return RelaxBatch(**fields)

    _PER_SAMPLE = ("d", "positions", "k_eff", "rest", "status", "iterations", "resets", "residual", "dt", "dt_bound")

    def __getitem__(self, i: int) -> "RelaxResult":
        return RelaxResult(self, int(i))

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    @functools.cached_property
    def converged(self) -> np.ndarray:
        return _frozen(self.status == CONVERGED)

    @functools.cached_property
    def n_slack(self) -> np.ndarray:
        return _frozen(self.slack.sum(axis=1))

    def message(self, i: int) -> str:
        # Python scalars: formatting numpy scalars costs several times more per sample
        s, it, nr, res = int(self.status[i]), int(self.iterations[i]), int(self.resets[i]), float(self.residual[i])
        if s == CONVERGED:
            text = (f"converged: largest residual force {res:.2e} N < tol {self.tol:.1e} N after {it} "
                    f"iterations ({nr} kinetic-energy resets)")
            n_slack = int(self.n_slack[i])
            if n_slack == self.slack.shape[1]:
                text += "; every spring is slack: the equilibrium is not unique (any shape with slack springs)"
            elif n_slack:
                text += f"; {n_slack} of {self.slack.shape[1]} springs slack"
            return text
        if s == MAX_ITER:
            return (f"not converged: iteration budget of {self.max_iter} used up with largest residual "
                    f"force {res:.2e} N > tol {self.tol:.1e} N (raise max_iter or tol)")
        why = "a node ran away" if s == DIVERGED else "positions became NaN or infinite"
        return (f"diverged: {why} after {it} iterations (time step {float(self.dt[i]):.3g} s, stability bound "
                f"{float(self.dt_bound[i]):.3g} s); the start geometry is returned, not a shape")


_KEPT_ARRAYS = ("d", "positions", "k_eff", "rest", "rod_lengths")  # what the derived arrays are computed from


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class RelaxResult:
    """One sample of a RelaxBatch, with scipy's OptimizeResult conventions for what it shares:
    `success` (bool), `nit` (iterations) and `message`; `status` is a name ("converged",
    "max_iter", "diverged", "not_finite", STATUS_NAMES), not scipy's integer code (that is
    `status_code`), and `x`, `fun` are `positions` and `energy_springs`. Its arrays are
    read-only views into the batch."""

    _ARRAYS = ("d", "positions", "lengths", "spring_lengths", "tensions", "slack", "energy_springs",
               "energy_paper_edge", "iterations", "resets", "residual", "rod_error", "dt", "dt_bound")

    def __init__(self, batch: RelaxBatch, i: int):
        # O(1): every field is read from the batch on first use (the batch computes each derived
        # array once for all its samples), so iterating a batch costs little per sample
        self._batch, self._i = batch, i
        self.status_code = int(batch.status[i])
        self.converged = self.success = self.status_code == CONVERGED
        self.status = STATUS_NAMES[self.status_code]

    _ALIASES = {"nit": "iterations", "x": "positions", "fun": "energy_springs"}  # scipy's names

    def __getattr__(self, name):
        field = RelaxResult._ALIASES.get(name, name)
        if field not in RelaxResult._ARRAYS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        value = getattr(self._batch, field)[self._i]
        setattr(self, name, value)
        return value

    @functools.cached_property
    def message(self) -> str:
        return self._batch.message(self._i)

    @functools.cached_property
    def n_slack(self) -> int:
        return int(self._batch.n_slack[self._i])

    @property
    def seconds(self) -> float:
        """Wall time of the whole batch this sample was solved in, s."""
        return self._batch.seconds

    @property
    def unique(self) -> bool:
        """Is the equilibrium unique up to rigid motion? (tangent stiffness, see stability.py)"""
        from .stability import is_unique
        b, i = self._batch, self._i
        return is_unique(b.robot, self.positions, self.d, b.k_eff[i], b.rest[i] - self.d, b.rod_lengths)

    def __repr__(self) -> str:
        return f"<RelaxResult {self.status}: {self.message}>"


def relax(robot, d, x0=None, *, options: SolverOptions | None = None, tol: float | None = None,
          max_iter: int | None = None, dt: float | np.ndarray | None = None, k_eff=None, l0_sum=None,
          rod_length=None, scene: Scene = FORM_FINDING) -> RelaxBatch:
    """Relax `robot` for actuation `d` ([n_edges] or [batch, n_edges], m).

    x0: start positions [n_nodes, 3] or [batch, n_nodes, 3] (default: the robot's initial
    geometry; a previous equilibrium starts faster). dt: time step in s (default:
    DT_SAFETY x the stability bound). k_eff, l0_sum: per-edge effective stiffness and summed
    rest length overriding the robot's springs, broadcastable to [batch, n_edges].
    rod_length: per-rod lengths overriding the robot's (broadcastable to [n_rods]).
    scene: what is modelled besides the springs and rods (scene.py; default free-floating).
    options: tol and max_iter as a SolverOptions (default balanced); tol=, max_iter= override it.
    """
    # A warm single solve is one kernel call of tens of microseconds: the Python around it only
    # reads what _Own prepared once per robot, and checks only what the caller gave (issue 13).
    tol, max_iter = _tol_and_budget(options, tol, max_iter)
    given = d
    d = np.array(d, dtype=np.float64, ndmin=2)  # a copy: the batch keeps d, never the caller's buffer
    if d.ndim != 2 or d.shape[1] != robot.n_edges:
        raise InvalidValue(f"relax: actuation d has shape {np.shape(given)}, robot {robot.name!r} takes [n_edges] or "
                           f"[batch, n_edges] with n_edges = {robot.n_edges}")
    n_batch, n_edges = d.shape
    own = _own(robot)
    # ndarray.repeat: one call where broadcast_to + copy take several (each costs a microsecond)
    k = own.k[None].repeat(n_batch, axis=0) if k_eff is None else _per_sample(k_eff, d.shape, "k_eff", copy=True)
    rest = np.add(d, own.l0_sum if l0_sum is None else _per_sample(l0_sum, d.shape, "l0_sum"), order="C")
    rods_len = own.rod_length.copy() if rod_length is None else \
        _per_sample(rod_length, (len(robot.rods),), "rod_length", copy=True)
    if x0 is None:
        start = own.initial
        x = start[None].repeat(n_batch, axis=0)
    else:
        start = np.asarray(x0, dtype=np.float64)
        if start.shape not in ((own.n_nodes, 3), (n_batch, own.n_nodes, 3)):
            raise InvalidValue(f"relax: start positions x0 have shape {start.shape}, robot {robot.name!r} takes "
                               f"[{own.n_nodes}, 3] or [{n_batch}, {own.n_nodes}, 3] (batch of {n_batch})")
        x = np.empty((n_batch, own.n_nodes, 3))
        x[:] = start
    # what comes from the robot was checked once (_own); only the caller's is checked here
    _check_inputs(d, None if k_eff is None else k, rest, None if rod_length is None else rods_len,
                  x0 is None or np.isfinite(start).all(), robot)
    contact = _contact_terms(robot) if scene.rod_contact else None
    if contact is not None:  # a stiff contact spring at a rod end lowers the stable step (stable_time_step)
        bound = stable_time_step(robot, k, extra_k=2.0 * contact[1])
    else:
        bound = own.bound.repeat(n_batch) if k_eff is None else stable_time_step(robot, k)
    if dt is None:
        step = own.step.repeat(n_batch) if k_eff is None and contact is None else DT_SAFETY * bound
    else:
        step = _per_sample(dt, (n_batch,), "dt", copy=True)
        if not (np.isfinite(step).all() and (step > 0).all()):
            bad = step[~(np.isfinite(step) & (step > 0))][0]
            raise InvalidValue(f"relax: time step dt must be a positive, finite number of seconds, got {bad!r}")
    blowup = own.blowup if rod_length is None else 100.0 * float(np.max(rods_len))

    rods_t, edges_t, source, kept = tables(robot, scene)
    if scene.mirror_half:
        check_mirror_symmetric(robot, d, x)
        # C-contiguous, as the kernel was compiled for (a fancy index along axis 1 is not)
        xs, ks, rests = (np.ascontiguousarray(a[:, i]) for a, i in ((x, kept), (k, source), (rest, source)))
    else:
        xs, ks, rests = x, k, rest

    status = np.empty(n_batch, np.int64)
    iterations = np.empty(n_batch, np.int64)
    resets = np.empty(n_batch, np.int64)
    residual = np.empty(n_batch, np.float64)
    t0 = time.perf_counter()
    _run_kernel(xs, rods_t, edges_t, ks, rests, rods_len, own.node_mass, step, tol, max_iter, blowup,
                own.gravity_load if scene.gravity else own.no_load, scene.ground, status, iterations, resets, residual,
                contact=contact)
    seconds = time.perf_counter() - t0
    if scene.mirror_half:
        x = unfold(robot, xs)

    if n_batch and np.maximum.reduce(status) >= DIVERGED:
        bad = status >= DIVERGED
        x[bad] = np.broadcast_to(start, x.shape)[bad]  # never hand out a blown-up shape
    for kept_array in (d, k, rest, x, rods_len):  # what derived values are computed from: read-only
        kept_array.setflags(write=False)
    return RelaxBatch(robot=robot, d=d, positions=x, k_eff=k, rest=rest, rod_lengths=rods_len,
                      status=status, iterations=iterations, resets=resets, residual=residual,
                      dt=step, dt_bound=bound, tol=tol, max_iter=max_iter, seconds=seconds, scene=scene)


_BALANCED = SolverOptions()


def _tol_and_budget(options, tol, max_iter) -> tuple[float, int]:
    """(tol, max_iter) of `options` (default balanced) with the explicit ones taking precedence,
    checked by SolverOptions; no new SolverOptions when nothing overrides the one given."""
    options = options or _BALANCED
    if tol is not None or max_iter is not None:
        options = options.replace(**{k: v for k, v in (("tol", tol), ("max_iter", max_iter)) if v is not None})
    return float(options.tol), int(options.max_iter)


def _contact_terms(robot) -> tuple[np.ndarray, float, float]:
    """Rod contact's kernel arguments: (rod pairs that may touch, penalty stiffness N/m, gap m)."""
    return rod_pairs(robot).copy(), contact_stiffness(robot), 2.0 * float(robot.rod_radius)


def contact_stiffness(robot) -> float:
    """Rod contact's penalty stiffness (N/m): CONTACT_K_PER_K_EFF x the robot file's stiffest edge
    (the nominal springs, so that a sample's result does not depend on the others' k_eff)."""
    return CONTACT_K_PER_K_EFF * float(np.max(robot.k_eff))


def _run_kernel(x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load, ground, *out,
                contact=None):
    """The batch on the kernel that is fastest at its size (benchmarks/issue13.py measures the switch)."""
    n_batch = len(x)
    args = (x, rods, edges, k, rest, rod_length, mass, dt, tol, max_iter, blowup, load)
    if contact is not None:  # per sample (the contacts branch per pair and sample), serial or one per thread
        serial = n_batch < kernel.PARALLEL_FROM
        run = kernel.relax_contact_serial if serial else kernel.relax_contact_many
        args = (*args, ground, *contact, *out)
    elif n_batch < kernel.PARALLEL_FROM:
        run, args = kernel.relax_serial, (*args, ground, *out)
    elif ground:  # the contact active set branches per node and sample: one sample per thread
        run, args = kernel.relax_many, (*args, ground, *out)
    else:
        run, args = kernel.relax_lanes, (*args, *out, kernel.chunk_lanes(n_batch, numba.get_num_threads()))
    _announce_compile(run, args)
    if run in (kernel.relax_serial, kernel.relax_contact_serial):
        run(*args)
        return
    with _PARALLEL:  # one parallel region at a time (see _PARALLEL)
        run(*args)


# numba's workqueue threading layer (its fallback without TBB or OpenMP) aborts the process
# (exit 134) when two Python threads launch parallel regions at once: a lab's `dask worker` with
# several threads runs searches concurrently. A parallel kernel already spreads one batch over
# every core, so solving two at once gains nothing: the parallel kernels take turns under this
# lock whatever the layer (cost measured in docs/solver.md). The serial kernel holds the GIL.
_PARALLEL = threading.Lock()


_CHECKED: set = set()


def _announce_compile(dispatcher, args) -> None:
    """Say on stderr when calling kernel function `dispatcher` with `args` must first compile it.

    Numba compiles on a fresh install (or after an upgrade or a change of the kernel) and
    then loads the machine code from its disk cache; compiling takes seconds in which a
    command would otherwise be silent. The call's types are looked up in numba's cache
    index once per function and process, before its first call. Only on a terminal, as the
    progress bars: output captured for a program (a test's CliRunner mixes stderr into
    stdout) stays what the command prints.
    """
    if dispatcher in _CHECKED:
        return
    _CHECKED.add(dispatcher)
    if dispatcher.signatures or not sys.stderr.isatty():
        return
    try:
        sig = tuple(dispatcher.typeof_pyval(a) for a in args)
        key = dispatcher._cache._index_key(sig, dispatcher.targetctx.codegen())
        cached = key in dispatcher._cache._cache_file._load_index()  # {} if absent or stale
    except Exception:  # numba's internals moved: say nothing rather than fail a solve
        return
    if not cached:
        print(f"tenslab: compiling the relaxation kernel ({dispatcher.__name__}) for this machine; "
              "once per install, this takes a few seconds", file=sys.stderr, flush=True)


class _Own(typing.NamedTuple):
    """What relax() reads from a robot on every call, prepared and checked once per robot object."""

    k: np.ndarray  # [E] k_eff, C-contiguous float64
    bound: np.ndarray  # [1] stability bound of the robot's own springs, s
    step: np.ndarray  # [1] the default time step, DT_SAFETY x bound
    rod_length: np.ndarray  # [R]
    blowup: float  # m: a node this far from the start's centroid has run away (100 rod lengths)
    l0_sum: np.ndarray  # [E]
    initial: np.ndarray  # [N, 3] the default start
    n_nodes: int
    node_mass: float
    no_load: np.ndarray  # [3] the constant force on every node without gravity (zero) ...
    gravity_load: np.ndarray  # [3] ... and with it


@functools.lru_cache(maxsize=64)
def _own(robot) -> _Own:
    """The robot's own springs, rods and start for relax(), checked once per robot object
    (robots are frozen and hash by identity; the cache keeps the robot alive)."""
    k = _per_sample(robot.k_eff, (robot.n_edges,))
    rods_len = _per_sample(robot.rod_length, (len(robot.rods),))
    _check_inputs(np.zeros(1), k, np.ones(1), rods_len, True)
    bound = np.array([stable_time_step(robot, k)])
    return _Own(k, bound, DT_SAFETY * bound, rods_len, 100.0 * float(np.max(rods_len)), robot.l0_sum,
                np.asarray(robot.initial_positions, dtype=np.float64), robot.n_nodes, robot.node_mass,
                np.zeros(3), np.array([0.0, 0.0, -robot.node_mass * GRAVITY]))


def _check_inputs(d, k, rest, rods_len, x0_ok, robot=None):
    """Refuse input no physics can relax, naming the value and what is allowed (InvalidValue)
    instead of returning NaN shapes or "converging" on a spring of negative rest length.

    k or rods_len None: already checked (the robot's own, `_own`). robot: names the edges.
    """
    # rest = d + l0 is finite and positive only if d is in range; the common path is two reductions
    rest_ok = rest.size == 0 or (bool(np.minimum.reduce(rest, axis=None) > 0.0)
                                 and math.isfinite(np.add.reduce(rest, axis=None)))
    if not rest_ok:
        finite = np.isfinite(d)
        if not finite.all():
            raise InvalidValue(f"relax: actuation d{_at(robot, finite)} is {float(d[~finite][0])!r}: "
                               "it must be a finite length in m")
        good = np.isfinite(rest)
        if not good.all():
            raise InvalidValue(f"relax: spring rest length l0{_at(robot, good)} is not finite; it must be a finite length in m")
        positive = rest > 0.0
        if not positive.all():
            b, e = (int(i[0]) for i in np.nonzero(~positive))
            l0 = float(rest[b, e] - d[b, e])
            raise InvalidValue(f"relax: actuation d{_at(robot, positive)} = {float(d[b, e]):g} m leaves edge "
                               f"{_edge(robot, e)} a rest length d + l0 = {float(rest[b, e]):g} m; "
                               f"a spring's rest length must be > 0 (d > {-l0:g} m)")
    if k is not None and not (np.isfinite(k).all() and (k > 0).all()):
        good = np.isfinite(k) & (k > 0)
        raise InvalidValue(f"relax: spring stiffness k_eff{_at(robot, good)} is {float(k[~good][0])!r} N/m: "
                           "it must be > 0 and finite")
    if rods_len is not None and not (np.isfinite(rods_len).all() and (rods_len > 0).all()):
        good = np.isfinite(rods_len) & (rods_len > 0)
        raise InvalidValue(f"relax: rod length {float(rods_len[~good][0])!r} m (rod {int(np.flatnonzero(~good)[0])}) "
                           "must be > 0 and finite")
    if not x0_ok:
        raise InvalidValue("relax: start positions x0 contain NaN or infinite values; they must be finite, in m")


def _at(robot, good) -> str:
    """Where the first False of `good` ([B, E] or [E]) is: "[sample 2, edge 1-3]" (an empty text without a robot)."""
    good = np.asarray(good)
    index = [int(i[0]) for i in np.nonzero(~good)]
    if robot is None or not index:
        return ""
    *sample, e = index
    many = sample and good.shape[0] > 1  # a batch of one is named by its edge alone
    return "[" + (f"sample {sample[0]}, " if many else "") + f"edge {_edge(robot, e)}]"


def _edge(robot, e: int) -> str:
    try:
        return robot.edge_name(e)
    except Exception:  # noqa: BLE001 (a name is only for the message)
        return str(e)


def _per_sample(value, shape, name: str | None = None, copy: bool = False) -> np.ndarray:
    """A C-contiguous, writable float64 array of `shape` (broadcast, copied only when needed,
    always when `copy`: a batch keeps it, and a caller's buffer may change).

    Writable even when the caller's is not: numba compiles a read-only array as another type,
    so a read-only input would cost a second compilation of the kernel.
    name: what the value is, for the error when its shape does not broadcast to `shape`.
    """
    value = np.asarray(value, dtype=np.float64)
    if value.shape == shape and value.flags.c_contiguous and value.flags.writeable and not copy:
        return value
    # a copy: ascontiguousarray would hand back a read-only broadcast view as it is when its
    # layout is already C ([E] to [1, E]), and that compiled a second, read-only kernel
    out = np.empty(shape)
    try:
        out[:] = value
    except ValueError:
        raise InvalidValue(f"relax: {name or 'a value'} has shape {value.shape}, which does not fit "
                           f"{list(shape)} (one per {'sample and edge' if len(shape) == 2 else 'entry'})") from None
    return out
