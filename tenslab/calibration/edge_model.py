"""The in-robot fit's forward model: the fit poses relaxed for a raw parameter vector, and the
exact Jacobian of the predicted lengths and tension readings.

Predictions are one batched relax call (warm-started from the previous equilibria, tight
force tolerance); the Jacobian with respect to rest and ln k is exact, by implicit
differentiation of the equilibria (`sensitivity.py`); gain, tension gain and offset enter in
closed form.
"""

from __future__ import annotations

import numpy as np

from ..relax.options import CALIBRATION_PRESET, SolverOptions
from .fit_errors import InRobotFitError
from .layout import split
from .sensitivity import sensitivities
from .stance import Stance

# The relaxations' options unless the caller chooses (tenslab calibrate --accuracy): tight
# (1e-9 N), because the exact Jacobian assumes precise equilibria.
SOLVER = SolverOptions.preset(CALIBRATION_PRESET)
MIN_REST_M = 1e-3  # the smallest slack length (d + l0_sum) a fit's trial step gives the solver (EdgeModel.rest)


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
        require_converged(batch, "fit poses")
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


def require_converged(batch, what):
    if not batch.converged.all():
        i = int(np.flatnonzero(~batch.converged)[0])
        raise InRobotFitError(f"the solver did not converge on {(~batch.converged).sum()} {what} "
                              f"(first: sample {i}: {batch[i].message})")


def rms_error(robot, d, measured, k_eff, rest, options: SolverOptions | None = None,
              stance: Stance = Stance()) -> float:
    batch = stance.relax(robot, d, options=options or SOLVER, k_eff=k_eff, l0_sum=np.broadcast_to(rest, d.shape))
    require_converged(batch, "evaluation poses")
    return float(np.sqrt(np.nanmean((batch.lengths - measured) ** 2)))  # over the edges with length sensors
