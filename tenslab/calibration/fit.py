"""The in-robot fit: each edge's effective rest length and relative stiffness from measured
edge lengths (and spool tensions), through the solver.

What edge lengths can tell apart (docs/calibration.md):

* per edge the model sees one effective spring: tension k_e * max(L - d - c_e, 0) with
  c_e = sum of the springs' l0 + the actuator's zero offset. Lengths fix c_e, never its two
  parts: the zero offset and l0 are told apart only by a bench measurement of l0;
* scaling every k by one factor leaves the relaxed shape unchanged (forces scale, the rods
  are rigid), so lengths give stiffness only relative to the others; the overall scale
  comes from force data: a bench fit, or spool tensions (motor current);
* relative stiffness shows where tensions vary enough between poses; whether it does is
  read off the fit's Jacobian, not assumed.

Parameters: c_e (m) and u_e = ln(k_e / k_prior_e). Without force data the u are kept at
zero mean (the geometric mean of k stays the prior's): that is the gauge of the exact null
direction, removed by an orthonormal basis of zero-sum vectors. Residuals are predicted
minus measured mean lengths (tensions) over the fit poses, in units of their standard error.
The Jacobian is forward differences in one batched relax call (perturbations x poses),
warm-started from the current equilibria, at a tight force tolerance.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from scipy import optimize

from ..errors import TenslabError
from ..relax import relax

TOL = 1e-9  # N: tight, so that finite differences of lengths are clean
STEP_REST = 1e-5  # m, finite-difference step of c
STEP_LOGK = 1e-4  # finite-difference step of ln k
REST_THRESHOLD = 1e-3  # m: a rest length with a larger standard error is reported as not identified
LOGK_THRESHOLD = 0.02  # relative stiffness with a larger standard error (2 %) is not identified
DEFAULT_LENGTH_SIGMA = 1e-3  # m per reading, when the recording has a single reading per pose
DEFAULT_TENSION_SIGMA = 0.5  # N per reading, likewise
# singular values below this x the largest span a null direction: forward differences leave
# ~1e-6 in an exact one (six-rod: uniform ln k), and 1e-4 already means a standard error in
# the hundreds of mm or % along it
NULL_RTOL = 1e-4
ROBUST_SCALE = 3.0  # soft-L1 loss: residuals beyond ~3 standard errors count less
MAX_ROUNDS = 3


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


# -- the model: lengths (and tensions) of the fit poses as a function of (c, u) ---------------

class EdgeModel:
    """Relaxes the poses for parameters (c, u), warm-starting from the last equilibria."""

    def __init__(self, robot, d, k_prior):
        self.robot, self.d, self.k_prior = robot, np.asarray(d, float), np.asarray(k_prior, float)
        self.x = None

    def solve(self, c, u):
        batch = relax(self.robot, self.d, self.x, tol=TOL, k_eff=self.k_prior * np.exp(u),
                      l0_sum=np.broadcast_to(c, self.d.shape))
        _require_converged(batch, "fit poses")
        self.x = batch.positions
        return batch

    def jacobian(self, c, u, columns):
        """d(lengths, tensions)/d(params) for parameter indices `columns` (c: 0..E-1, u: E..2E-1).

        Returns (dL [B, E, P], dT [B, E, P]) by forward differences in one relax call."""
        base = self.solve(c, u)
        n_pose, n_edge = self.d.shape
        columns = np.asarray(columns, int)
        rest = np.tile(c, (len(columns), n_pose, 1))
        logk = np.tile(u, (len(columns), n_pose, 1))
        steps = np.where(columns < n_edge, STEP_REST, STEP_LOGK)
        for p, (col, h) in enumerate(zip(columns, steps)):
            (rest if col < n_edge else logk)[p, :, col % n_edge] += h
        batch = relax(self.robot, np.tile(self.d, (len(columns), 1)), np.tile(self.x, (len(columns), 1, 1)),
                      tol=TOL, k_eff=self.k_prior * np.exp(logk.reshape(-1, n_edge)),
                      l0_sum=rest.reshape(-1, n_edge))
        _require_converged(batch, "finite-difference poses")
        shape = (len(columns), n_pose, n_edge)
        d_len = (batch.lengths.reshape(shape) - base.lengths) / steps[:, None, None]
        d_ten = (batch.tensions.reshape(shape) - base.tensions) / steps[:, None, None]
        return np.moveaxis(d_len, 0, -1), np.moveaxis(d_ten, 0, -1), base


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


def _pooled_sd(values: np.ndarray) -> float:
    """Within-pose standard deviation over readings [B, R, E], pooled; NaN if one reading."""
    n_read = values.shape[1]
    if n_read < 2:
        return float("nan")
    return float(np.sqrt(np.nanmean(np.nanvar(values, axis=1, ddof=1))))


def prepare_data(rec, which: str) -> Data:
    pick = rec.select(which)
    lengths = rec.lengths[pick]
    sd = _pooled_sd(lengths)
    source = f"spread of {lengths.shape[1]} readings per pose"
    if not np.isfinite(sd) or sd <= 0:
        sd, source = DEFAULT_LENGTH_SIGMA, "assumed (one reading per pose)"
    n_read = lengths.shape[1]
    tensions, t_se = None, float("nan")
    if rec.tensions is not None and np.isfinite(rec.tensions[pick]).any():
        t_sd = _pooled_sd(rec.tensions[pick])
        t_sd = DEFAULT_TENSION_SIGMA if not np.isfinite(t_sd) or t_sd <= 0 else t_sd
        tensions, t_se = np.nanmean(rec.tensions[pick], axis=1), t_sd / np.sqrt(n_read)
    return Data(d=rec.d[pick], lengths=lengths.mean(axis=1), length_se=sd / np.sqrt(n_read),
                tensions=tensions, tension_se=t_se, length_sigma=sd, sigma_source=source)


def check_recording(rec) -> None:
    """Refuse a recording no fit can use, saying what is missing."""
    robot = rec.robot
    n_fit = int(rec.select("fit").sum())
    if n_fit < 3:
        raise InRobotFitError(f"only {n_fit} fit poses in the recording; the in-robot fit needs at least 3 "
                              f"(the schedule has {robot.n_edges + 1} + random ones)")
    for name, values in (("d", rec.d), ("length", rec.lengths)):
        bad = ~np.isfinite(values)
        if bad.any():
            raise InRobotFitError(f"{bad.sum()} {name} values are NaN or infinite (first at pose "
                                  f"{np.argwhere(bad)[0][0]}); every edge needs a reading in every pose")
    out = (rec.d < robot.d_min - 1e-9) | (rec.d > robot.d_max + 1e-9)
    if out.any():
        b, e = np.argwhere(out)[0]
        raise InRobotFitError(f"pose {b}: commanded d of edge {robot.edge_name(e)} = {rec.d[b, e]:.4f} m is "
                              f"outside the robot's range [{robot.d_min[e]:.3f}, {robot.d_max[e]:.3f}] m "
                              f"(wrong robot, or d not in metres?)")
    typical = robot.rest_lengths(robot.d_neutral)
    ratio = np.median(rec.lengths) / np.median(typical)
    if not 0.5 < ratio < 2.0:
        raise InRobotFitError(f"measured lengths (median {np.median(rec.lengths):.4g} m) are {ratio:.3g}x the "
                              f"robot's typical edge length: wrong units or wrong robot?")


# -- parameters ----------------------------------------------------------------------------

def zero_sum_basis(n: int) -> np.ndarray:
    """Orthonormal [n, n-1] basis of vectors summing to zero (the gauge of ln k without force data)."""
    q, _ = np.linalg.qr(np.eye(n) - 1.0 / n)
    return q[:, : n - 1]


@dataclasses.dataclass
class Layout:
    """Which parameters are free and how the free vector maps onto (c, u)."""

    n_edge: int
    free_rest: np.ndarray  # [E] bool
    free_logk: np.ndarray  # [E] bool
    gauge: bool  # u of the free edges kept at zero sum (no force data)

    @property
    def basis(self) -> np.ndarray:
        """[E, n_u] map from free stiffness coordinates to u."""
        cols = np.flatnonzero(self.free_logk)
        if len(cols) == 0:
            return np.zeros((self.n_edge, 0))
        inner = zero_sum_basis(len(cols)) if self.gauge else np.eye(len(cols))
        out = np.zeros((self.n_edge, inner.shape[1]))
        out[cols] = inner
        return out

    @property
    def n_free(self) -> int:
        return int(self.free_rest.sum()) + self.basis.shape[1]

    def unpack(self, theta, c0, u0):
        n_c = int(self.free_rest.sum())
        c = c0.copy()
        c[self.free_rest] = theta[:n_c]
        u = u0 + self.basis @ theta[n_c:]
        return c, u

    def pack(self, c, u, u0):
        return np.concatenate([c[self.free_rest], self.basis.T @ (u - u0)])

    def columns(self):
        """Raw parameter indices needed for the Jacobian (c: 0..E-1, u: E..2E-1)."""
        return np.concatenate([np.flatnonzero(self.free_rest), self.n_edge + np.flatnonzero(self.free_logk)])

    def reduce(self, jac_raw):
        """Jacobian wrt raw free columns [n, len(columns)] -> wrt the free vector theta."""
        n_c = int(self.free_rest.sum())
        basis_free = self.basis[self.free_logk]
        return np.hstack([jac_raw[:, :n_c], jac_raw[:, n_c:] @ basis_free])


# -- residuals -----------------------------------------------------------------------------

def _stack(data: Data, lengths, tensions):
    """Residual vector in standard errors: lengths, then measured tensions."""
    parts = [((lengths - data.lengths) / data.length_se).ravel()]
    if data.tensions is not None:
        seen = np.isfinite(data.tensions)
        parts.append(((tensions - data.tensions)[seen]) / data.tension_se)
    return np.concatenate(parts)


def _stack_jac(data: Data, d_len, d_ten):
    parts = [d_len.reshape(-1, d_len.shape[-1]) / data.length_se]
    if data.tensions is not None:
        parts.append(d_ten[np.isfinite(data.tensions)] / data.tension_se)
    return np.vstack(parts)


def _solve(model, data, layout, c0, u0, theta0, loss="soft_l1"):
    """Least squares (robust by default) over the free parameters; returns (c, u, scipy result)."""
    def fun(theta):
        c, u = layout.unpack(theta, c0, u0)
        batch = model.solve(c, u)
        return _stack(data, batch.lengths, batch.tensions)

    def jac(theta):
        c, u = layout.unpack(theta, c0, u0)
        d_len, d_ten, _ = model.jacobian(c, u, layout.columns())
        return layout.reduce(_stack_jac(data, d_len, d_ten))

    if layout.n_free == 0:
        return c0, u0, None
    scale = np.concatenate([np.full(int(layout.free_rest.sum()), 1e-3), np.full(layout.basis.shape[1], 0.02)])
    result = optimize.least_squares(fun, theta0, jac=jac, loss=loss, f_scale=ROBUST_SCALE, x_scale=scale,
                                    method="trf", tr_solver="lsmr", xtol=1e-8, ftol=1e-6, gtol=1e-8, max_nfev=50)
    c, u = layout.unpack(result.x, c0, u0)
    return c, u, result


# -- identifiability -----------------------------------------------------------------------

@dataclasses.dataclass
class Identifiability:
    rest_se: np.ndarray  # [E] m (inf where in an exact null direction)
    logk_se: np.ndarray  # [E]
    rest_identified: np.ndarray  # [E] bool
    logk_identified: np.ndarray  # [E] bool (relative to the geometric mean without force data)
    scale_identified: bool  # overall stiffness scale (force data)
    singular_values: np.ndarray  # of the Jacobian in units (mm, %) per standard error
    null_directions: list[str]  # exact null directions, described
    weakest: list[str]  # the least determined combinations, described
    chi2_per_dof: float
    se_inflation: float  # factor applied to the standard errors (sqrt of chi2/dof when > 1)


def identifiability(robot, model, data, c, u, force_data: bool) -> Identifiability:
    """Standard errors of every c_e and u_e from the full model's Jacobian at (c, u)."""
    n_edge = robot.n_edges
    full = Layout(n_edge, np.ones(n_edge, bool), np.ones(n_edge, bool), gauge=not force_data)
    d_len, d_ten, base = model.jacobian(c, u, full.columns())
    jac = full.reduce(_stack_jac(data, d_len, d_ten))
    resid = _stack(data, base.lengths, base.tensions)
    dof = max(len(resid) - jac.shape[1], 1)
    chi2 = float(np.sum(resid ** 2) / dof)
    inflation = max(1.0, np.sqrt(chi2))

    # columns in units of interest (1 mm, 1 %) so singular values compare across kinds
    units = np.concatenate([np.full(n_edge, 1e-3), np.full(full.basis.shape[1], 0.01)])
    # eigen-decomposition of the (small) normal matrix instead of an SVD of the tall Jacobian:
    # same directions, far less BLAS work (which competes with the solver's threads)
    scaled = jac * units
    eig, vecs = np.linalg.eigh(scaled.T @ scaled)
    order = np.argsort(eig)[::-1]
    sv, vt = np.sqrt(np.clip(eig[order], 0, None)), vecs[:, order].T
    keep = sv > NULL_RTOL * sv[0]
    cov_scaled = (vt[keep].T / sv[keep] ** 2) @ vt[keep] * inflation ** 2
    cov = cov_scaled * np.outer(units, units)
    # back from theta to (c, u): u = basis z
    to_raw = np.zeros((2 * n_edge, jac.shape[1]))
    to_raw[:n_edge, :n_edge] = np.eye(n_edge)
    to_raw[n_edge:, n_edge:] = full.basis
    cov_raw = to_raw @ cov @ to_raw.T
    se = np.sqrt(np.clip(np.diag(cov_raw), 0, None))
    in_null = np.zeros(2 * n_edge, bool)
    nulls = []
    for v in vt[~keep]:
        raw = to_raw @ (v * units)
        raw /= np.max(np.abs(raw))
        in_null |= np.abs(raw) > 0.05
        nulls.append(describe_direction(robot, raw))
    se[in_null] = np.inf
    rest_se, logk_se = se[:n_edge], se[n_edge:]
    weakest = []
    for i in np.argsort(sv)[: min(3, len(sv))]:
        if keep[i]:
            raw = to_raw @ (vt[i] * units)
            weakest.append(f"standard error {inflation / sv[i]:.3g} (unit: 1 mm of rest length, 1 % of k) along "
                           f"{describe_direction(robot, raw / np.max(np.abs(raw)))}")
    return Identifiability(rest_se=rest_se, logk_se=logk_se, rest_identified=rest_se < REST_THRESHOLD,
                           logk_identified=logk_se < LOGK_THRESHOLD, scale_identified=force_data,
                           singular_values=sv, null_directions=nulls, weakest=weakest,
                           chi2_per_dof=chi2, se_inflation=inflation)


def describe_direction(robot, raw: np.ndarray, top: int = 4) -> str:
    """'+1.00 rest 1-5, -0.71 ln k 2-7, ...': the largest components of a parameter direction."""
    n_edge = robot.n_edges
    order = np.argsort(-np.abs(raw))[:top]
    terms = [f"{raw[i]:+.2f} {'rest' if i < n_edge else 'ln k'} {robot.edge_name(i % n_edge)}" for i in order]
    rest = int(np.sum(np.abs(raw) > 0.05)) - len(order)
    return ", ".join(terms) + (f" (+{rest} more)" if rest > 0 else "")


# -- the whole fit -------------------------------------------------------------------------

@dataclasses.dataclass
class InRobotFit:
    robot: object
    prior: Prior
    rest: np.ndarray  # [E] c_e: slack length = d + c_e, m
    logk: np.ndarray  # [E] u_e = ln(k_e / k_prior_e)
    ident: Identifiability
    data_fit: Data
    rms: dict  # {"fit"|"holdout": {"nominal": m, "prior": m, "calibrated": m}}
    not_identified: list[str]
    n_poses: dict
    n_readings: int
    seconds: float
    nfev: int
    rounds: int
    tension_data: bool

    @property
    def k_eff(self) -> np.ndarray:
        return self.prior.k_eff * np.exp(self.logk)

    @property
    def k_eff_se(self) -> np.ndarray:
        """Absolute k standard error: relative error when the scale is fixed, NaN if not identified."""
        se = self.k_eff * self.ident.logk_se
        return np.where(self.ident.logk_identified, se, np.nan)


def rms_error(robot, d, measured, k_eff, rest) -> float:
    batch = relax(robot, d, tol=TOL, k_eff=k_eff, l0_sum=np.broadcast_to(rest, d.shape))
    _require_converged(batch, "evaluation poses")
    return float(np.sqrt(np.mean((batch.lengths - measured) ** 2)))


def fit_recording(rec, prior: Prior | None = None) -> InRobotFit:
    """Fit every identifiable edge parameter of a recording (see module docstring)."""
    t0 = time.perf_counter()
    robot = rec.robot
    check_recording(rec)
    prior = nominal_prior(robot) if prior is None else prior
    data = prepare_data(rec, "fit")
    force_data = data.tensions is not None
    n_edge = robot.n_edges
    c0, u0 = prior.l0_sum.copy(), np.zeros(n_edge)
    model = EdgeModel(robot, data.d, prior.k_eff)
    _refuse_all_slack(model.solve(c0, u0), robot)

    # round 1: rest lengths only (they are what lengths determine best), then look at the
    # full model's Jacobian there; free what it identifies, fix the rest at the prior; repeat
    layout = Layout(n_edge, np.ones(n_edge, bool), np.zeros(n_edge, bool), gauge=not force_data)
    # plain least squares first: far from the solution every residual is large, where a robust
    # loss only slows the steps down; the robust loss takes over from there
    c, u, result = _solve(model, data, layout, c0, u0, layout.pack(c0, u0, u0), loss="linear")
    nfev, rounds = result.nfev, 1
    ident = identifiability(robot, model, data, c, u, force_data)
    for rounds in range(2, MAX_ROUNDS + 1):
        new = Layout(n_edge, ident.rest_identified.copy(), ident.logk_identified.copy(), gauge=not force_data)
        if rounds > 2 and np.array_equal(new.free_rest, layout.free_rest) and np.array_equal(
                new.free_logk, layout.free_logk):
            break
        layout = new
        c = np.where(layout.free_rest, c, c0)
        u = np.where(layout.free_logk, u, 0.0)
        c, u, result = _solve(model, data, layout, c0, u0, layout.pack(c, u, u0))
        nfev += 0 if result is None else result.nfev
        ident = identifiability(robot, model, data, c, u, force_data)
    rms = _rms_table(rec, prior, c, u)
    return InRobotFit(robot=robot, prior=prior, rest=c, logk=u, ident=ident, data_fit=data, rms=rms,
                      not_identified=_not_identified(robot, prior, ident, force_data),
                      n_poses={s: int(rec.select(s).sum()) for s in ("fit", "holdout")},
                      n_readings=int(rec.lengths.shape[1]), seconds=time.perf_counter() - t0, nfev=int(nfev),
                      rounds=rounds, tension_data=force_data)


def _refuse_all_slack(batch, robot):
    taut = ~batch.slack
    if not taut.any():
        raise InRobotFitError("every edge is slack in every fit pose (under the prior model): lengths then "
                              "say nothing about springs; use poses that tension the robot "
                              f"(e.g. the neutral of {robot.name})")


def _rms_table(rec, prior, c, u) -> dict:
    robot = rec.robot
    nominal = nominal_prior(robot)
    out = {}
    for which in ("fit", "holdout"):
        pick = rec.select(which)
        if not pick.any():
            continue
        d, measured = rec.d[pick], rec.mean_lengths[pick]
        out[which] = {"nominal": rms_error(robot, d, measured, nominal.k_eff, nominal.l0_sum),
                      "prior": rms_error(robot, d, measured, prior.k_eff, prior.l0_sum),
                      "calibrated": rms_error(robot, d, measured, prior.k_eff * np.exp(u), c)}
    return out


def _not_identified(robot, prior, ident, force_data) -> list[str]:
    """Plain-language list of what this fit could not determine (and so did not guess)."""
    names = robot.edge_names()
    out = []
    if not force_data and not prior.k_measured.all():
        out.append("overall stiffness scale: every k scaled by one factor leaves the relaxed shape unchanged; "
                   f"kept at the {prior.source} value")
    separated = prior.l0_measured
    if not separated.all():
        which = "every edge" if not separated.any() else ", ".join(n for n, s in zip(names, separated) if not s)
        out.append(f"zero offset vs spring l0 ({which}): lengths fix only their sum, the effective rest length; "
                   "a bench fit of l0 separates them")
    for e in np.flatnonzero(~ident.rest_identified):
        out.append(f"rest length of edge {names[e]} (standard error {ident.rest_se[e] * 1e3:.3g} mm): "
                   f"kept at the {prior.source} value")
    bad_k = np.flatnonzero(~ident.logk_identified)
    if len(bad_k):
        out.append(f"relative stiffness of {len(bad_k)} edge(s) (standard error above "
                   f"{LOGK_THRESHOLD:.0%}): {', '.join(names[e] for e in bad_k)}: kept at the {prior.source} value")
    out.extend(f"exact null direction: {text}" for text in ident.null_directions)
    return out
