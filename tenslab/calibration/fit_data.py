"""What the in-robot fit is given: mean measurements per pose and their standard errors,
checked before any fit, and the residuals in standard errors (predicted minus measured)."""

from __future__ import annotations

import dataclasses

import numpy as np

from .fit_errors import InRobotFitError

DEFAULT_LENGTH_SIGMA = 1e-3  # m per reading, when the recording has a single reading per pose
DEFAULT_TENSION_SIGMA = 0.5  # N per reading, likewise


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

def residuals(data: Data, lengths, tensions):
    """Residual vector in standard errors: measured lengths, then measured tensions."""
    parts = [(lengths - data.lengths)[np.isfinite(data.lengths)] / data.length_se]
    if data.tensions is not None:
        seen = np.isfinite(data.tensions)
        parts.append((tensions - data.tensions)[seen] / data.tension_se)
    return np.concatenate(parts)


def residual_jacobian(data: Data, d_len, d_ten):
    parts = [d_len[np.isfinite(data.lengths)] / data.length_se]
    if data.tensions is not None:
        parts.append(d_ten[np.isfinite(data.tensions)] / data.tension_se)
    return np.vstack(parts)
