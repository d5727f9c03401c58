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

This module runs the fit (`fit_recording`: rounds of least squares, each freeing what the
last one identified) and holds its result (`InRobotFit`). Its parts, each a module:

    stance.py       how the forward model holds the robot: free-floating or standing on
                    each pose's polygon (`Stance`, `choose_stance`)
    layout.py       the prior (`Prior`), the parameter blocks (`BLOCKS`) and which are free,
                    with the gauge of the overall scale (`Layout`, `choose_gauge`)
    edge_model.py   the edge model: the poses relaxed for a parameter vector and its exact
                    Jacobian (`EdgeModel`, `rms_error`)
    fit_data.py     the measurements, checked, and the residuals in standard errors
    identify.py     what the recording identifies (`identifiability`)
    fit_text.py     the report's words (`describe_direction`, `not_identified`)
    fit_errors.py   InRobotFitError

Every name those modules export is importable from here as before.
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING

import numpy as np
from scipy import optimize

from ..relax.options import SolverOptions
from .edge_model import SOLVER, EdgeModel, require_converged, rms_error
from .fit_data import (
    DEFAULT_LENGTH_SIGMA,
    DEFAULT_TENSION_SIGMA,
    Data,
    check_recording,
    prepare_data,
    residual_jacobian,
    residuals,
)
from .fit_errors import InRobotFitError
from .fit_text import describe_direction, not_identified
from .identify import NULL_RTOL, Identifiability, identifiability
from .layout import (
    BLOCKS,
    LABELS,
    THRESHOLDS,
    UNIT_TEXT,
    UNITS,
    Layout,
    Prior,
    choose_gauge,
    full_layout,
    nominal_prior,
    prior_vector,
    reference_d,
    split,
    zero_sum_basis,
)
from .stance import AUTO_SCENE, ON_FLOOR_M, SCENES, Stance, check_scene, choose_stance, standing_poses

if TYPE_CHECKING:
    from ..robots.model import Robot

__all__ = [
    "AUTO_SCENE", "BLOCKS", "DEFAULT_LENGTH_SIGMA", "DEFAULT_TENSION_SIGMA", "LABELS", "MAX_ROUNDS", "NULL_RTOL",
    "ON_FLOOR_M", "ROBUST_SCALE", "SCENES", "SOLVER", "THRESHOLDS", "UNITS", "UNIT_TEXT", "Data", "EdgeModel",
    "Identifiability", "InRobotFit", "InRobotFitError", "Layout", "Prior", "Stance", "check_recording",
    "check_scene", "choose_gauge", "choose_stance", "describe_direction", "fit_recording", "full_layout",
    "identifiability", "nominal_prior", "not_identified", "prepare_data", "prior_vector", "reference_d",
    "require_converged", "residual_jacobian", "residuals", "rms_error", "split", "standing_poses",
    "zero_sum_basis",
]

ROBUST_SCALE = 3.0  # soft-L1 loss: residuals beyond ~3 standard errors count less
MAX_ROUNDS = 4


def _solve(model, data, layout: Layout, raw0, loss="soft_l1"):
    """Least squares (robust by default) over the free parameters; returns (raw, scipy result)."""
    m = layout.matrix()
    if m.shape[1] == 0:
        return raw0, None
    anchor = raw0 - m @ (m.T @ raw0)

    def fun(theta):
        return residuals(data, *model.predict(anchor + m @ theta))

    def jac(theta):
        d_len, d_ten, _ = model.jacobian(anchor + m @ theta)
        return residual_jacobian(data, d_len, d_ten) @ m

    scale = np.abs(m.T) @ np.repeat([UNITS[b] for b in BLOCKS], layout.n_edge)
    # lsmr's trust-region step works in a 2-D subspace: scipy fails on a single free parameter
    solver = "lsmr" if m.shape[1] > 1 else "exact"
    result = optimize.least_squares(fun, m.T @ raw0, jac=jac, loss=loss, f_scale=ROBUST_SCALE, x_scale=scale,
                                    method="trf", tr_solver=solver, xtol=1e-8, ftol=1e-8, gtol=1e-8, max_nfev=100)
    return anchor + m @ result.x, result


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
                      not_identified=not_identified(robot, prior, ident, full, scale_from),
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
