"""What the recording identifies: standard errors of every parameter from the fit's Jacobian,
its null directions and weakest ones.

Relative stiffness shows where tensions vary enough between poses; whether it does is read off
the Jacobian, not assumed. A parameter whose standard error exceeds its threshold
(layout.THRESHOLDS) is not identified: the fit keeps it as the prior had it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .fit_data import residual_jacobian, residuals
from .fit_text import describe_direction
from .layout import BLOCKS, THRESHOLDS, UNIT_TEXT, UNITS, Layout, split

# singular values below this x the largest span a null direction (an exact one comes out at
# ~1e-8 of the largest; 1e-4 already means a standard error of thousands of units along it)
NULL_RTOL = 1e-4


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
    jac = residual_jacobian(data, d_len, d_ten) @ m
    resid = residuals(data, *model.predict(raw, base))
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
