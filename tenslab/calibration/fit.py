"""The in-robot fit: each edge's effective rest length, relative stiffness and actuator
conversion from measured edge lengths (and spool tensions), through the solver.

What the data can tell apart (docs/calibration.md):

* per edge the model sees one effective spring: tension k_e * max(L - rest_e, 0) with
  rest_e = d + c_e + g_e (d - d_ref_e): c_e = the springs' l0 + the actuator's zero offset
  (at d_ref, mid-range), g_e the actuator's gain error (a spool radius off by g_e). Lengths
  fix c_e, never its two parts: the zero offset and l0 are told apart only by a bench l0;
* scaling every k by one factor leaves the relaxed shape unchanged (forces scale, the rods
  are rigid): lengths give stiffness only relative to the others. Spool tensions read
  through motor current give k times the current constant, so they fix the overall scale
  only together with an assumption about the constants (right on average) or a bench k;
* relative stiffness shows where tensions vary enough between poses; whether it does is
  read off the fit's Jacobian, not assumed.

Parameters, in blocks of one value per edge (`BLOCKS`): rest c_e (m), logk u_e =
ln(k_e / k_prior_e), gain g_e, tgain a_e and toffset b_e of the tension reading (measured =
exp(a_e) * true + b_e). One block carries the gauge of the exact null direction (the
overall scale), removed by an orthonormal basis of zero-sum vectors. Residuals are
predicted minus measured mean lengths (tensions) over the fit poses, in standard errors.
Predictions are one batched relax call (warm-started from the previous equilibria, tight
force tolerance); the Jacobian with respect to c and u is exact, by implicit
differentiation of the equilibria (`sensitivity.py`); g, a and b enter in closed form.

The forward model holds the robot as it was measured (`Stance`): free-floating (PAPER.md's
form-finding, eqs 3-14: a robot hung up, or a model without a floor) or `standing`: on the
floor under its weight (gravity on the rods' masses, a frictionless ground; relax/scene.py),
each pose on the polygon the robot's ground contacts reported for it. A robot on the floor
sags under its own weight by more than the deviations the fit looks for (docs/calibration.md:
~10 mm of edge length on the six-rod): a free-floating fit of it bends the springs to
mimic the sag and returns rest lengths wrong by up to 12 mm.
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING

import numpy as np
from scipy import optimize

from ..errors import TenslabError
from ..policies.polygons import polygon_stood_on
from ..relax import relax
from ..relax.options import CALIBRATION_PRESET, SolverOptions
from ..relax.scene import FORM_FINDING, GRAVITY, Scene, place_on, with_rod_contact
from .sensitivity import sensitivities

if TYPE_CHECKING:
    from ..robots.model import Robot

# The relaxations' options unless the caller chooses (tenslab calibrate --accuracy): tight
# (1e-9 N), because the exact Jacobian assumes precise equilibria.
SOLVER = SolverOptions.preset(CALIBRATION_PRESET)
BLOCKS = ("rest", "logk", "gain", "tgain", "toffset")
LABELS = {"rest": "rest", "logk": "ln k", "gain": "gain", "tgain": "ln tension gain", "toffset": "tension offset"}
UNITS = {"rest": 1e-3, "logk": 0.01, "gain": 0.01, "tgain": 0.01, "toffset": 0.1}  # 1 mm, 1 %, 0.1 N
UNIT_TEXT = "1 mm of rest length, 1 % of k, gain or tension gain, 0.1 N of tension offset"
# a parameter whose standard error exceeds its threshold is reported as not identified
THRESHOLDS = {"rest": 1e-3, "logk": 0.02, "gain": 0.005, "tgain": 0.02, "toffset": 0.5}
DEFAULT_LENGTH_SIGMA = 1e-3  # m per reading, when the recording has a single reading per pose
DEFAULT_TENSION_SIGMA = 0.5  # N per reading, likewise
# singular values below this x the largest span a null direction (an exact one comes out at
# ~1e-8 of the largest; 1e-4 already means a standard error of thousands of units along it)
NULL_RTOL = 1e-4
ROBUST_SCALE = 3.0  # soft-L1 loss: residuals beyond ~3 standard errors count less
MAX_ROUNDS = 4
SCENES = ("free", "standing")  # the fit's forward model: free-floating, or standing on the floor
AUTO_SCENE = "auto"  # standing when the recording has ground contacts, else free
MIN_REST_M = 1e-3  # the smallest slack length (d + l0_sum) a fit's trial step gives the solver (EdgeModel.rest)
ON_FLOOR_M = 1e-9  # a relaxed node this close to the ground (the solver puts them at z = 0) is held by it


@dataclasses.dataclass(frozen=True)
class Stance:
    """How the forward model holds the robot in each pose: free-floating (`free`) or `standing`
    on the floor under its weight, pose b on polygon `bases[b]` (node indices)."""

    name: str = "free"
    bases: tuple[tuple[int, ...], ...] | None = None
    rod_contact: bool | None = None  # None: as the robot needs it (relax/scene.py needs_rod_contact)

    @property
    def standing(self) -> bool:
        return self.name == "standing"

    def scene(self, robot) -> Scene:
        """The solver's scene: standing or free, with rod contact where the robot needs it (the
        twelve-rod: a real robot's rods cannot pass through each other, relax/scene.py)."""
        return with_rod_contact(Scene(gravity=True, ground=True) if self.standing else FORM_FINDING, robot,
                                self.rod_contact)

    def subset(self, pick: np.ndarray) -> "Stance":
        if self.bases is None:
            return self
        return Stance(self.name, tuple(b for b, keep in zip(self.bases, pick) if keep), self.rod_contact)

    def load(self, robot):
        """The force on every node (its share of the rods' weight), or None."""
        return np.array([0.0, 0.0, -robot.node_mass * GRAVITY]) if self.standing else None

    def contact(self, positions):
        """[B, N] bool: the nodes the floor holds, or None (free-floating)."""
        return np.asarray(positions)[..., 2] <= ON_FLOOR_M if self.standing else None

    def relax(self, robot, d, x0=None, options=None, **springs):
        """Every pose relaxed as it is held; a standing pose starts from its free shape set on its base."""
        if self.standing and x0 is None:
            free = relax(robot, d, options=options, scene=with_rod_contact(FORM_FINDING, robot, self.rod_contact),
                         **springs)
            x0 = np.stack([place_on(x, base) for x, base in zip(free.positions, self.bases)])
        return relax(robot, d, x0, options=options, scene=self.scene(robot), **springs)


def check_scene(scene: str) -> str:
    """`scene` if it is one the fit knows (auto, free, standing), else InRobotFitError."""
    if scene not in (AUTO_SCENE, *SCENES):
        raise InRobotFitError(f"scene {scene!r} is not one of {AUTO_SCENE}, {', '.join(SCENES)}")
    return scene


def choose_stance(rec, scene: str | None) -> Stance:
    """The fit's stance from `scene` (free, standing, or auto/None: standing when the recording
    says which nodes touched the floor in each pose); TenslabError for what cannot be. A
    standing pose whose touching nodes are not three of one polygon (the robot on a side,
    rocking) gets the base None: `fit_recording` leaves it out."""
    scene = check_scene(AUTO_SCENE if scene is None else scene)
    ground = getattr(rec, "ground", None)
    if scene == AUTO_SCENE:
        scene = "standing" if ground is not None else "free"
    if scene == "free":
        return Stance("free")
    if ground is None:
        raise InRobotFitError("scene standing needs the nodes touching the floor in each pose (the recording's "
                              "'ground' column, from the robot's ground contacts, STAT gnd=); this recording has "
                              "none: fit it with scene free")
    polygons = [p for group in rec.robot.polygons.values() for p in group]
    bases = [polygon_stood_on(polygons, touching or ()) for touching in ground]
    return Stance("standing", tuple(None if b is None else tuple(int(n) for n in b) for b in bases))


def standing_poses(rec, stance: Stance):
    """(the recording without the poses that stood on no polygon, the stance of the rest, what was left out)."""
    keep = np.array([b is not None for b in stance.bases]) if stance.standing else np.ones(len(rec.d), bool)
    if keep.all():
        return rec, stance, []
    left_out = [f"pose {b} ({rec.labels[b]}, {rec.sets[b]}): touching the floor with nodes "
                f"{', '.join(str(rec.robot.label(n)) for n in rec.ground[b]) or 'none'}, not three of one polygon "
                "(on a side or rocking): left out of the standing fit" for b in np.flatnonzero(~keep)]
    rest = dataclasses.replace(rec, d=rec.d[keep], lengths=rec.lengths[keep], sets=rec.sets[keep],
                               labels=rec.labels[keep], ground=[g for g, k in zip(rec.ground, keep) if k],
                               tensions=None if rec.tensions is None else rec.tensions[keep])
    return rest, stance.subset(keep), left_out


class InRobotFitError(TenslabError):
    """The recording cannot support an in-robot fit; the message says what is missing."""


@dataclasses.dataclass(frozen=True)
class Prior:
    """What is assumed before the in-robot fit, per edge: the robot's nominal or a bench fit."""

    spring_k: np.ndarray  # [E, S]
    spring_l0: np.ndarray  # [E, S]
    spring_k_se: np.ndarray  # [E, S], NaN where nominal (not measured)
    spring_l0_se: np.ndarray  # [E, S], NaN where nominal
    source: str = "nominal"

    @property
    def k_eff(self) -> np.ndarray:
        return 1.0 / np.sum(1.0 / self.spring_k, axis=1)

    @property
    def l0_sum(self) -> np.ndarray:
        return self.spring_l0.sum(axis=1)

    @property
    def l0_measured(self) -> np.ndarray:
        """[E] bool: every spring of the edge has a bench l0, so its zero offset can be separated."""
        return np.isfinite(self.spring_l0_se).all(axis=1)

    @property
    def k_measured(self) -> np.ndarray:
        return np.isfinite(self.spring_k_se).all(axis=1)


def nominal_prior(robot) -> Prior:
    nan = np.full(robot.spring_k.shape, np.nan)
    return Prior(robot.spring_k.copy(), robot.spring_l0.copy(), nan, nan.copy(), "nominal")


def reference_d(robot) -> np.ndarray:
    """The actuation at which c_e is the rest offset: mid-range, so gain and offset decorrelate."""
    return 0.5 * (robot.d_min + robot.d_max)


# -- parameters: blocks of one value per edge, flattened block by block ---------------------

def prior_vector(prior: Prior) -> np.ndarray:
    n = len(prior.l0_sum)
    return np.concatenate([prior.l0_sum, np.zeros(4 * n)])


def split(raw: np.ndarray, n_edge: int) -> dict[str, np.ndarray]:
    return {name: raw[i * n_edge:(i + 1) * n_edge] for i, name in enumerate(BLOCKS)}


def zero_sum_basis(n: int) -> np.ndarray:
    """Orthonormal [n, n-1] basis of vectors summing to zero."""
    q, _ = np.linalg.qr(np.eye(n) - 1.0 / n)
    return q[:, : n - 1]


@dataclasses.dataclass
class Layout:
    """Which parameters are free, and the gauge: raw = anchor + M theta, M orthonormal."""

    free: dict[str, np.ndarray]  # block -> [E] bool
    gauge: str | None  # block whose free values are kept at zero sum (fixed mean)

    @property
    def n_edge(self) -> int:
        return len(self.free["rest"])

    def matrix(self) -> np.ndarray:
        n = self.n_edge
        cols = []
        for i, name in enumerate(BLOCKS):
            idx = np.flatnonzero(self.free[name])
            if len(idx) == 0:
                continue
            inner = zero_sum_basis(len(idx)) if name == self.gauge else np.eye(len(idx))
            block = np.zeros((len(BLOCKS) * n, inner.shape[1]))
            block[i * n + idx] = inner
            cols.append(block)
        return np.hstack(cols) if cols else np.zeros((len(BLOCKS) * n, 0))


def full_layout(n_edge: int, gains: bool, tension_edges: np.ndarray, gauge: str | None) -> Layout:
    on, off = np.ones(n_edge, bool), np.zeros(n_edge, bool)
    return Layout({"rest": on, "logk": on.copy(), "gain": on.copy() if gains else off,
                   "tgain": tension_edges.copy(), "toffset": tension_edges.copy()}, gauge)


# -- the model -----------------------------------------------------------------------------

class EdgeModel:
    """Relaxes the fit poses for a raw parameter vector, warm-starting from the last equilibria."""

    def __init__(self, robot, d, k_prior, d_ref, options: SolverOptions | None = None, stance: Stance = Stance()):
        self.robot, self.d, self.k_prior, self.d_ref = robot, np.asarray(d, float), np.asarray(k_prior, float), d_ref
        self.options, self.x, self.stance = options or SOLVER, None, stance

    def rest(self, p: dict) -> np.ndarray:
        """The solver's l0_sum per pose: slack length minus d, the slack length held at MIN_REST_M
        or more. A trust-region trial step far from the data can ask for a slack length <= 0,
        which the solver refuses (InvalidValue): held there the step only scores badly and the
        trust region shrinks, where the fit used to stop with the solver's error."""
        return np.maximum(p["rest"] + p["gain"] * (self.d - self.d_ref), MIN_REST_M - self.d)

    def solve(self, raw):
        p = split(raw, self.robot.n_edges)
        batch = self.stance.relax(self.robot, self.d, self.x, options=self.options,
                                  k_eff=self.k_prior * np.exp(p["logk"]), l0_sum=self.rest(p))
        _require_converged(batch, "fit poses")
        self.x = batch.positions
        return batch

    def predict(self, raw, batch=None):
        """(lengths [B, E], tension readings [B, E]) for raw parameters."""
        batch = self.solve(raw) if batch is None else batch
        p = split(raw, self.robot.n_edges)
        return batch.lengths, np.exp(p["tgain"]) * batch.tensions + p["toffset"]

    def jacobian(self, raw):
        """d(lengths, tension readings)/d(raw) as ([B, E, 5E], [B, E, 5E]), and the relaxed batch.

        Rest and ln k by implicit differentiation of the equilibrium (sensitivity.py); the
        gain, tension gain and offset in closed form from those."""
        n_pose, n_edge = self.d.shape
        p = split(raw, n_edge)
        base = self.solve(raw)
        k = self.k_prior * np.exp(p["logk"])
        dl_rest, dl_logk, dt_rest, dt_logk = sensitivities(self.robot, base.positions, k, self.d + self.rest(p),
                                                           self.stance.load(self.robot),
                                                           self.stance.contact(base.positions),
                                                           self.stance.scene(self.robot).rod_contact)
        lever = (self.d - self.d_ref)[:, None, :]  # gain g_e moves pose b's rest of edge e by d_be - d_ref_e
        scale = np.exp(p["tgain"])[None, :, None]  # tension readings: exp(a) * T + b
        d_len = np.concatenate([dl_rest, dl_logk, dl_rest * lever, np.zeros_like(dl_rest), np.zeros_like(dl_rest)], -1)
        d_ten = np.concatenate([dt_rest, dt_logk, dt_rest * lever], -1) * scale
        tension_block = np.zeros((n_pose, n_edge, n_edge))
        diag = np.arange(n_edge)
        tension_block[:, diag, diag] = np.exp(p["tgain"]) * base.tensions
        offset_block = np.broadcast_to(np.eye(n_edge), (n_pose, n_edge, n_edge))
        d_ten = np.concatenate([d_ten, tension_block, offset_block], -1)
        return d_len, d_ten, base


def _require_converged(batch, what):
    if not batch.converged.all():
        i = int(np.flatnonzero(~batch.converged)[0])
        raise InRobotFitError(f"the solver did not converge on {(~batch.converged).sum()} {what} "
                              f"(first: sample {i}: {batch[i].message})")


# -- the data ------------------------------------------------------------------------------

@dataclasses.dataclass
class Data:
    """Mean measurements of a set of poses and their standard errors."""

    d: np.ndarray  # [B, E]
    lengths: np.ndarray  # [B, E]
    length_se: float
    tensions: np.ndarray | None  # [B, E], NaN where not measured
    tension_se: float
    length_sigma: float  # per reading
    sigma_source: str

    @property
    def tension_edges(self) -> np.ndarray:
        """[E] bool: edges with a tension reading in some pose."""
        if self.tensions is None:
            return np.zeros(self.lengths.shape[1], bool)
        return np.isfinite(self.tensions).any(axis=0)


def _pooled_sd(values: np.ndarray) -> float:
    """Within-pose standard deviation over readings [B, R, E], pooled; NaN if one reading."""
    seen = np.isfinite(values).all(axis=1)  # pose-edge pairs with every reading
    if values.shape[1] < 2 or not seen.any():
        return float("nan")
    return float(np.sqrt(np.mean(np.var(values, axis=1, ddof=1)[seen])))


def prepare_data(rec, which: str) -> Data:
    pick = rec.select(which)
    lengths = rec.lengths[pick]
    n_read = lengths.shape[1]
    sd, source = _pooled_sd(lengths), f"spread of {n_read} readings per pose"
    if not np.isfinite(sd) or sd <= 0:
        sd, source = DEFAULT_LENGTH_SIGMA, "assumed (one reading per pose)"
    tensions, t_se = None, float("nan")
    if rec.tensions is not None and np.isfinite(rec.tensions[pick]).any():
        t_sd = _pooled_sd(rec.tensions[pick])
        t_sd = DEFAULT_TENSION_SIGMA if not np.isfinite(t_sd) or t_sd <= 0 else t_sd
        tensions, t_se = rec.tensions[pick].mean(axis=1), t_sd / np.sqrt(n_read)  # NaN: no reading
    return Data(d=rec.d[pick], lengths=lengths.mean(axis=1), length_se=sd / np.sqrt(n_read),  # NaN: no sensor
                tensions=tensions, tension_se=t_se, length_sigma=sd, sigma_source=source)


def check_recording(rec) -> None:
    """Refuse a recording no fit can use, saying what is missing."""
    robot = rec.robot
    n_fit = int(rec.select("fit").sum())
    if n_fit < 3:
        raise InRobotFitError(f"only {n_fit} fit poses in the recording; the in-robot fit needs at least 3 "
                              f"(the schedule has {robot.n_edges + 1} + random ones)")
    bad = ~np.isfinite(rec.d)
    if bad.any():
        raise InRobotFitError(f"{bad.sum()} commanded d values are NaN or infinite (first at pose "
                              f"{np.argwhere(bad)[0][0]}); every pose needs every edge's actuation")
    # an edge without a length sensor has no length in any reading; a gap anywhere else is a fault
    missing = ~np.isfinite(rec.lengths)
    partial = missing.any(axis=(0, 1)) & ~missing.all(axis=(0, 1))
    if partial.any():
        e = int(np.flatnonzero(partial)[0])
        b = int(np.argwhere(missing[:, :, e])[0][0])
        raise InRobotFitError(f"edge {robot.edge_name(e)}: length is NaN or infinite in {missing[:, :, e].sum()} "
                              f"readings (first at pose {b}) but not in others; an edge without a length sensor "
                              f"has no length in any reading, one with a sensor needs every reading")
    if missing.all() and (rec.tensions is None or not np.isfinite(rec.tensions).any()):
        raise InRobotFitError("the recording has no length and no tension readings: nothing to fit")
    out = (rec.d < robot.d_min - 1e-9) | (rec.d > robot.d_max + 1e-9)
    if out.any():
        b, e = np.argwhere(out)[0]
        raise InRobotFitError(f"pose {b}: commanded d of edge {robot.edge_name(e)} = {rec.d[b, e]:.4f} m is "
                              f"outside the robot's range [{robot.d_min[e]:.3f}, {robot.d_max[e]:.3f}] m "
                              f"(wrong robot, or d not in metres?)")
    if not missing.all():
        median = np.nanmedian(rec.lengths)
        ratio = median / np.median(robot.rest_lengths(robot.d_neutral))
        if not 0.5 < ratio < 2.0:
            raise InRobotFitError(f"measured lengths (median {median:.4g} m) are {ratio:.3g}x the robot's "
                                  f"typical edge length: wrong units or wrong robot?")


# -- residuals -----------------------------------------------------------------------------

def _stack(data: Data, lengths, tensions):
    """Residual vector in standard errors: measured lengths, then measured tensions."""
    parts = [(lengths - data.lengths)[np.isfinite(data.lengths)] / data.length_se]
    if data.tensions is not None:
        seen = np.isfinite(data.tensions)
        parts.append((tensions - data.tensions)[seen] / data.tension_se)
    return np.concatenate(parts)


def _stack_jac(data: Data, d_len, d_ten):
    parts = [d_len[np.isfinite(data.lengths)] / data.length_se]
    if data.tensions is not None:
        parts.append(d_ten[np.isfinite(data.tensions)] / data.tension_se)
    return np.vstack(parts)


def _solve(model, data, layout: Layout, raw0, loss="soft_l1"):
    """Least squares (robust by default) over the free parameters; returns (raw, scipy result)."""
    m = layout.matrix()
    if m.shape[1] == 0:
        return raw0, None
    anchor = raw0 - m @ (m.T @ raw0)

    def fun(theta):
        return _stack(data, *model.predict(anchor + m @ theta))

    def jac(theta):
        d_len, d_ten, _ = model.jacobian(anchor + m @ theta)
        return _stack_jac(data, d_len, d_ten) @ m

    scale = np.abs(m.T) @ np.repeat([UNITS[b] for b in BLOCKS], layout.n_edge)
    # lsmr's trust-region step works in a 2-D subspace: scipy fails on a single free parameter
    solver = "lsmr" if m.shape[1] > 1 else "exact"
    result = optimize.least_squares(fun, m.T @ raw0, jac=jac, loss=loss, f_scale=ROBUST_SCALE, x_scale=scale,
                                    method="trf", tr_solver=solver, xtol=1e-8, ftol=1e-8, gtol=1e-8, max_nfev=100)
    return anchor + m @ result.x, result


# -- identifiability -----------------------------------------------------------------------

@dataclasses.dataclass
class Identifiability:
    se: dict[str, np.ndarray]  # block -> [E] standard errors (inf where in a null direction, NaN if not fitted)
    identified: dict[str, np.ndarray]  # block -> [E] bool (False where not fitted)
    singular_values: np.ndarray  # of the Jacobian in UNITS per standard error
    null_directions: list[str]
    weakest: list[str]
    chi2_per_dof: float
    se_inflation: float  # factor applied to the standard errors (sqrt of chi2/dof when > 1)


def identifiability(robot, model, data, raw, layout: Layout) -> Identifiability:
    """Standard errors of every parameter of `layout` from the Jacobian at `raw`."""
    n_edge = robot.n_edges
    m = layout.matrix()
    d_len, d_ten, base = model.jacobian(raw)
    jac = _stack_jac(data, d_len, d_ten) @ m
    resid = _stack(data, *model.predict(raw, base))
    dof = max(len(resid) - jac.shape[1], 1)
    chi2 = float(np.sum(resid ** 2) / dof)
    inflation = max(1.0, np.sqrt(chi2))

    units_raw = np.repeat([UNITS[b] for b in BLOCKS], n_edge)
    units = np.sqrt(np.sum((m * units_raw[:, None]) ** 2, axis=0))  # unit of each theta column
    scaled = jac * units
    # eigen-decomposition of the small normal matrix instead of an SVD of the tall Jacobian:
    # same directions, far less BLAS work (which competes with the solver's threads)
    eig, vecs = np.linalg.eigh(scaled.T @ scaled)
    order = np.argsort(eig)[::-1]
    sv, vt = np.sqrt(np.clip(eig[order], 0, None)), vecs[:, order].T
    keep = sv > NULL_RTOL * sv[0]
    cov_theta = ((vt[keep].T / sv[keep] ** 2) @ vt[keep]) * np.outer(units, units) * inflation ** 2
    cov_raw = m @ cov_theta @ m.T
    se_raw = np.sqrt(np.clip(np.diag(cov_raw), 0, None))
    in_null = np.zeros(len(se_raw), bool)
    nulls, weakest = [], []
    for i in range(len(sv)):
        if not keep[i]:
            direction = m @ (vt[i] * units) / units_raw  # in UNITS of each raw parameter
            direction = direction / np.max(np.abs(direction))
            in_null |= np.abs(direction) > 0.05
            nulls.append(describe_direction(robot, direction))
    for i in np.argsort(sv):
        if keep[i] and len(weakest) < 3:
            direction = m @ (vt[i] * units) / units_raw
            weakest.append(f"standard error {inflation / sv[i]:.3g} (unit: {UNIT_TEXT}) along "
                           f"{describe_direction(robot, direction / np.max(np.abs(direction)))}")
    fitted = np.concatenate([layout.free[b] for b in BLOCKS])
    se_raw = np.where(in_null, np.inf, np.where(fitted, se_raw, np.nan))
    se = split(se_raw, n_edge)
    identified = {b: np.nan_to_num(se[b], nan=np.inf) < THRESHOLDS[b] for b in BLOCKS}
    return Identifiability(se=se, identified=identified, singular_values=sv, null_directions=nulls,
                           weakest=weakest, chi2_per_dof=chi2, se_inflation=inflation)


def describe_direction(robot, raw: np.ndarray, top: int = 4) -> str:
    """'+1.00 rest 1-5, -0.71 ln k 2-7, ...': the largest components of a parameter direction."""
    n_edge = robot.n_edges
    order = np.argsort(-np.abs(raw))[:top]
    terms = [f"{raw[i]:+.2f} {LABELS[BLOCKS[i // n_edge]]} {robot.edge_name(i % n_edge)}" for i in order]
    rest = int(np.sum(np.abs(raw) > 0.05)) - len(order)
    return ", ".join(terms) + (f" (+{rest} more)" if rest > 0 else "")


# -- the whole fit -------------------------------------------------------------------------

@dataclasses.dataclass
class InRobotFit:
    robot: Robot
    prior: Prior
    params: dict[str, np.ndarray]  # block -> [E], see BLOCKS
    d_ref: np.ndarray  # [E] actuation at which `rest` holds
    ident: Identifiability
    data_fit: Data
    rms: dict  # {"fit"|"holdout": {"nominal": m, "prior": m, "calibrated": m}}
    not_identified: list[str]
    scale_from: str  # where the overall stiffness scale comes from
    n_poses: dict
    n_readings: int
    seconds: float
    nfev: int
    rounds: int
    stance: Stance = Stance()  # how the forward model held the robot (free, or standing on each pose's base)
    left_out: list = dataclasses.field(default_factory=list)  # poses not fitted, and why (standing on no polygon)

    @property
    def rest(self) -> np.ndarray:
        return self.params["rest"]

    @property
    def logk(self) -> np.ndarray:
        return self.params["logk"]

    @property
    def k_eff(self) -> np.ndarray:
        return self.prior.k_eff * np.exp(self.params["logk"])

    @property
    def k_eff_se(self) -> np.ndarray:
        """Standard error of k_eff (relative to the overall scale when that is the prior's); NaN if not identified."""
        return np.where(self.ident.identified["logk"], self.k_eff * self.ident.se["logk"], np.nan)

    @property
    def tension_data(self) -> bool:
        return bool(self.data_fit.tension_edges.any())

    def rest_lengths(self, d) -> np.ndarray:
        """Slack lengths of every edge for commanded actuation d [..., E]."""
        return np.asarray(d) + self.rest + self.params["gain"] * (np.asarray(d) - self.d_ref)


def rms_error(robot, d, measured, k_eff, rest, options: SolverOptions | None = None,
              stance: Stance = Stance()) -> float:
    batch = stance.relax(robot, d, options=options or SOLVER, k_eff=k_eff, l0_sum=np.broadcast_to(rest, d.shape))
    _require_converged(batch, "evaluation poses")
    return float(np.sqrt(np.nanmean((batch.lengths - measured) ** 2)))  # over the edges with length sensors


def choose_gauge(tension_edges: np.ndarray, prior: Prior, fit_tension_conversion: bool) -> tuple[str | None, str]:
    """The block carrying the overall-scale gauge, and where the stiffness scale comes from."""
    if not tension_edges.any():
        return "logk", "bench" if prior.k_measured.all() else prior.source
    if not fit_tension_conversion:
        return None, "spool tensions (motor current, conversion as recorded)"
    if prior.k_measured.all():
        return "logk", "bench"
    return "tgain", "spool tensions (motor current; current constants right on average)"


def fit_recording(rec, prior: Prior | None = None, *, gains: bool | None = None,
                  fit_tension_conversion: bool = True, options: SolverOptions | None = None,
                  scene: str | None = None, rod_contact: bool | None = None) -> InRobotFit:
    """Fit every identifiable edge parameter of a recording (see module docstring).

    gains: fit an actuator gain per edge (default: on spool robots, whose spool radius is
    uncertain; lead screws of linear actuators are not). fit_tension_conversion: fit each
    spool edge's tension reading (gain and offset of the current-to-tension conversion).
    options: SolverOptions of every relaxation (default SOLVER, the precise preset: the exact
    Jacobian assumes precise equilibria). scene: the forward model's stance (`choose_stance`:
    free, standing, or auto: standing when the recording has the poses' ground contacts).
    rod_contact: the forward model keeps the rods apart (default None: where the robot needs it,
    the twelve-rod; relax/scene.py).
    """
    t0 = time.perf_counter()
    robot = rec.robot
    stance = dataclasses.replace(choose_stance(rec, scene), rod_contact=rod_contact)
    rec, stance, left_out = standing_poses(rec, stance)
    check_recording(rec)
    prior = nominal_prior(robot) if prior is None else prior
    gains = robot.edge_kind == "spool" if gains is None else gains
    data = prepare_data(rec, "fit")
    n_edge = robot.n_edges
    tension_edges = data.tension_edges if fit_tension_conversion else np.zeros(n_edge, bool)
    gauge, scale_from = choose_gauge(data.tension_edges, prior, fit_tension_conversion)
    d_ref = reference_d(robot)
    model = EdgeModel(robot, data.d, prior.k_eff, d_ref, options, stance.subset(rec.select("fit")))
    raw_prior = prior_vector(prior)
    _refuse_all_slack(model.solve(raw_prior), robot)

    # round 1: every parameter the recording could inform, plain least squares from the prior
    # (far from the solution every residual is large, where a robust loss only slows the
    # steps). Then the Jacobian there says what the data identifies: free exactly that, put
    # the rest back to the prior, refit with the robust loss; repeat until the set is stable.
    full = full_layout(n_edge, gains, tension_edges, gauge)
    layout = full
    raw, result = _solve(model, data, layout, raw_prior, loss="linear")
    nfev, rounds = result.nfev, 1
    ident = identifiability(robot, model, data, raw, full)
    for rounds in range(2, MAX_ROUNDS + 1):
        new = Layout({b: ident.identified[b] & full.free[b] for b in BLOCKS}, gauge)
        if rounds > 2 and all(np.array_equal(new.free[b], layout.free[b]) for b in BLOCKS):
            break
        layout = new
        fixed = ~np.concatenate([layout.free[b] for b in BLOCKS])
        raw = np.where(fixed, raw_prior, raw)
        raw, result = _solve(model, data, layout, raw)
        nfev += 0 if result is None else result.nfev
        ident = identifiability(robot, model, data, raw, full)
    params = split(raw, n_edge)
    rms = _rms_table(rec, prior, params, d_ref, options, stance)
    return InRobotFit(robot=robot, prior=prior, stance=stance, left_out=left_out,
                      params={b: v.copy() for b, v in params.items()}, d_ref=d_ref,
                      ident=ident, data_fit=data, rms=rms,
                      not_identified=_not_identified(robot, prior, ident, full, scale_from),
                      scale_from=scale_from, n_poses={s: int(rec.select(s).sum()) for s in ("fit", "holdout")},
                      n_readings=int(rec.lengths.shape[1]), seconds=time.perf_counter() - t0, nfev=int(nfev),
                      rounds=rounds)


def _refuse_all_slack(batch, robot):
    if batch.slack.all():
        raise InRobotFitError("every edge is slack in every fit pose (under the prior model): lengths then "
                              "say nothing about springs; use poses that tension the robot "
                              f"(e.g. the neutral of {robot.name})")


def _rms_table(rec, prior, params, d_ref, options, stance) -> dict:
    robot = rec.robot
    nominal = nominal_prior(robot)
    out = {}
    for which in ("fit", "holdout"):
        pick = rec.select(which)
        if not pick.any() or not np.isfinite(rec.lengths).any():
            continue
        d, measured, held = rec.d[pick], rec.mean_lengths[pick], stance.subset(pick)
        out[which] = {"nominal": rms_error(robot, d, measured, nominal.k_eff, nominal.l0_sum, options, held),
                      "prior": rms_error(robot, d, measured, prior.k_eff, prior.l0_sum, options, held),
                      "calibrated": rms_error(robot, d, measured, prior.k_eff * np.exp(params["logk"]),
                                              params["rest"] + params["gain"] * (d - d_ref), options, held)}
    return out


def _not_identified(robot, prior, ident, full: Layout, scale_from: str) -> list[str]:
    """Plain-language list of what this fit could not determine (and so did not guess)."""
    names = robot.edge_names()
    out = []
    if full.gauge == "logk" and not prior.k_measured.all():
        out.append("overall stiffness scale: every k scaled by one factor leaves the relaxed shape unchanged; "
                   f"kept as in the prior ({prior.source})")
    if full.gauge == "tgain":
        out.append("overall stiffness scale vs the motor-current constants: spool tensions give k times the "
                   "constant; the constants are taken as right on average (geometric mean of the tension gains = 1)")
    separated = prior.l0_measured
    if not separated.all():
        which = "every edge" if not separated.any() else ", ".join(n for n, s in zip(names, separated) if not s)
        out.append(f"zero offset vs spring l0 ({which}): lengths fix only their sum, the effective rest length; "
                   "a bench fit of l0 separates them")
    for block in BLOCKS:
        bad = np.flatnonzero(full.free[block] & ~ident.identified[block])
        if len(bad):
            unit = {"rest": " m", "toffset": " N"}.get(block, "")
            out.append(f"{LABELS[block]} of {len(bad)} edge(s) (standard error above {THRESHOLDS[block]:g}{unit}): "
                       f"{', '.join(names[e] for e in bad)}: "
                       + (f"kept as in the prior ({prior.source})" if block in ("rest", "logk")
                          else "kept as the recorded conversion had it"))
    out.extend(f"null direction: {text}" for text in ident.null_directions)
    return out
