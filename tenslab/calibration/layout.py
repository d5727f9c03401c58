"""The in-robot fit's parameters: the prior, the blocks of one value per edge, which are free
and the gauge of the overall scale.

Parameters, in blocks of one value per edge (`BLOCKS`): rest c_e (m), logk u_e =
ln(k_e / k_prior_e), gain g_e, tgain a_e and toffset b_e of the tension reading (measured =
exp(a_e) * true + b_e). Per edge the model sees one effective spring: tension
k_e * max(L - rest_e, 0) with rest_e = d + c_e + g_e (d - d_ref_e). Scaling every k by one
factor leaves the relaxed shape unchanged, so one block carries the gauge of that exact null
direction, removed by an orthonormal basis of zero-sum vectors (`Layout`, `choose_gauge`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

BLOCKS = ("rest", "logk", "gain", "tgain", "toffset")
LABELS = {"rest": "rest", "logk": "ln k", "gain": "gain", "tgain": "ln tension gain", "toffset": "tension offset"}
UNITS = {"rest": 1e-3, "logk": 0.01, "gain": 0.01, "tgain": 0.01, "toffset": 0.1}  # 1 mm, 1 %, 0.1 N
UNIT_TEXT = "1 mm of rest length, 1 % of k, gain or tension gain, 0.1 N of tension offset"
# a parameter whose standard error exceeds its threshold is reported as not identified
THRESHOLDS = {"rest": 1e-3, "logk": 0.02, "gain": 0.005, "tgain": 0.02, "toffset": 0.5}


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



def choose_gauge(tension_edges: np.ndarray, prior: Prior, fit_tension_conversion: bool) -> tuple[str | None, str]:
    """The block carrying the overall-scale gauge, and where the stiffness scale comes from."""
    if not tension_edges.any():
        return "logk", "bench" if prior.k_measured.all() else prior.source
    if not fit_tension_conversion:
        return None, "spool tensions (motor current, conversion as recorded)"
    if prior.k_measured.all():
        return "logk", "bench"
    return "tgain", "spool tensions (motor current; current constants right on average)"
