"""Bench spring fit: F = k * max(l - l0, 0) from force-length samples (a load-cell rig).

The fit is scipy's `least_squares` with a robust loss (soft L1), whose scale is the
residuals' own robust spread (MAD), so a few bad samples (a slipped clamp, a spike of the
load cell) do not pull the line. Standard errors come from a case bootstrap of the whole
robust fit: the textbook covariance s^2 (J^T J)^-1 treats the robust loss's down-weighting
as if it were known in advance and is optimistic; it is kept in the result for comparison.

A fit the data cannot support is refused with a `BenchFitError` saying what is missing:
NaNs, too few points above l0, no slack-to-taut transition when l0 is to be fitted, a spring
that was never stretched.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from scipy import optimize, stats

from .tables import DataFileError, describe_rows, nan_rows, read_columns, read_csv, text_column

MIN_TAUT = 5  # points above l0 needed to fit k
MIN_SLACK = 3  # points at or below l0 needed to place the transition (when l0 is fitted)
OUTLIER_SIGMAS = 4.0  # |residual| beyond this many robust sigmas is counted as an outlier
N_BOOTSTRAP = 200
ANY_SPRING = "*"  # spring id of a fit that stands for every spring of the robot


class BenchFitError(DataFileError):
    """The data cannot support the requested fit; the message says what is missing."""


@dataclasses.dataclass
class SpringFit:
    """One spring's fit. SI units; `*_se` are bootstrap standard errors (see module doc)."""

    spring: str
    k: float
    l0: float
    k_se: float
    l0_se: float  # 0 when l0 was given, not fitted
    k_se_jacobian: float  # textbook (optimistic) standard errors, for comparison
    l0_se_jacobian: float
    l0_fixed: bool
    n_points: int
    n_taut: int
    n_slack: int
    n_outliers: int
    residual_rms: float  # N, every point
    residual_sigma: float  # N, robust (1.4826 MAD)
    length: np.ndarray
    force: np.ndarray
    source: str = ""
    se_method: str = f"case bootstrap of the robust fit ({N_BOOTSTRAP} resamples)"
    loss: str = "soft_l1"

    def predict(self, length) -> np.ndarray:
        return self.k * np.maximum(np.asarray(length, float) - self.l0, 0.0)

    @property
    def residuals(self) -> np.ndarray:
        return self.predict(self.length) - self.force

    @property
    def outliers(self) -> np.ndarray:
        return np.abs(self.residuals) > OUTLIER_SIGMAS * self.residual_sigma

    def summary(self) -> dict:
        """Everything but the samples, for files and JSON (SI units)."""
        return {"spring": self.spring, "k_N_per_m": self.k, "k_se_N_per_m": self.k_se, "l0_m": self.l0,
                "l0_se_m": self.l0_se, "l0_fixed": self.l0_fixed,
                "k_se_jacobian_N_per_m": self.k_se_jacobian, "l0_se_jacobian_m": self.l0_se_jacobian,
                "se_method": self.se_method, "loss": self.loss, "n_points": self.n_points,
                "n_taut": self.n_taut, "n_slack": self.n_slack, "n_outliers": self.n_outliers,
                "residual_rms_N": self.residual_rms, "residual_sigma_N": self.residual_sigma,
                "source": self.source}


def robust_sigma(residuals: np.ndarray) -> float:
    """1.4826 x median absolute deviation: the standard deviation for Gaussian noise."""
    r = np.asarray(residuals, float)
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def fit_spring(length, force, *, l0: float | None = None, spring: str = ANY_SPRING, source: str = "",
               n_bootstrap: int = N_BOOTSTRAP, seed: int = 0) -> SpringFit:
    """Fit k (and l0 unless given) to samples of spring length (m) and force (N)."""
    where = f"{source}: spring {spring!r}" if source else f"spring {spring!r}"
    length, force = _checked_samples(length, force, where)
    start = _initial_guess(length, force, l0, where)
    params, scale = _robust_fit(length, force, start, l0)
    k, rest = _unpack(params, l0)
    n_taut, n_slack = int(np.sum(length > rest)), int(np.sum(length <= rest))
    _check_support(length, force, k, rest, n_taut, n_slack, scale, l0, where)
    k_se, l0_se = _bootstrap_se(length, force, params, l0, scale, n_bootstrap, seed)
    k_se_j, l0_se_j = _jacobian_se(length, force, params, l0, scale)
    residuals = k * np.maximum(length - rest, 0.0) - force
    sigma = robust_sigma(residuals)
    return SpringFit(spring=spring, k=k, l0=rest, k_se=k_se, l0_se=l0_se, k_se_jacobian=k_se_j,
                     l0_se_jacobian=l0_se_j, l0_fixed=l0 is not None, n_points=len(length), n_taut=n_taut,
                     n_slack=n_slack, n_outliers=int(np.sum(np.abs(residuals) > OUTLIER_SIGMAS * sigma)),
                     residual_rms=float(np.sqrt(np.mean(residuals ** 2))), residual_sigma=sigma,
                     length=length, force=force, source=source)


def _checked_samples(length, force, where):
    length, force = np.asarray(length, float).ravel(), np.asarray(force, float).ravel()
    if length.shape != force.shape:
        raise BenchFitError(f"{where}: {len(length)} lengths but {len(force)} forces")
    for name, values in (("length", length), ("force", force)):
        rows = nan_rows(values)
        if rows:
            raise BenchFitError(f"{where}: {name} is NaN or infinite in {len(rows)} sample(s) "
                                f"(data rows {describe_rows(rows)}); remove or re-measure them")
    if len(length) < MIN_TAUT:
        raise BenchFitError(f"{where}: only {len(length)} samples; a fit needs at least {MIN_TAUT} "
                            f"with the spring stretched (and {MIN_SLACK} slack ones to fit l0)")
    return length, force


def _initial_guess(length, force, l0, where):
    """Theil-Sen line through the clearly loaded samples: robust to outliers, no tuning."""
    # noise from neighbouring samples (sorted by length), before any model is fitted
    noise = robust_sigma(np.diff(force[np.argsort(length)])) / np.sqrt(2.0)
    high = np.percentile(force, 95)
    loaded = force > 0.25 * high
    if high <= 10 * noise or loaded.sum() < 2 or np.ptp(length[loaded]) == 0:
        raise BenchFitError(f"{where}: all slack: no sample carries force above the noise (95th percentile "
                            f"{high:.3g} N, noise {noise:.3g} N); the spring was never stretched")
    slope, intercept, _, _ = stats.theilslopes(force[loaded], length[loaded])
    if slope <= 0:
        raise BenchFitError(f"{where}: force does not grow with length (slope {slope:.3g} N/m); "
                            f"check the columns (length and force swapped? wrong sign?)")
    return np.array([slope]) if l0 is not None else np.array([slope, -intercept / slope])


def _unpack(params, l0):
    return float(params[0]), float(params[1] if l0 is None else l0)


def _residual_fn(length, force, l0):
    def residuals(p):
        k, rest = _unpack(p, l0)
        return k * np.maximum(length - rest, 0.0) - force
    return residuals


def _robust_fit(length, force, start, l0):
    """Soft-L1 fit whose scale is re-estimated once from its own residuals."""
    fun = _residual_fn(length, force, l0)
    scale = max(robust_sigma(fun(start)), 1e-9 * max(1.0, np.max(np.abs(force))))
    params = start
    for _ in range(2):
        x_scale = np.array([abs(params[0]), 1e-3])[:len(params)]
        params = optimize.least_squares(fun, params, loss="soft_l1", f_scale=scale, x_scale=x_scale).x
        scale = max(robust_sigma(fun(params)), 1e-9 * max(1.0, np.max(np.abs(force))))
    return params, scale


def _check_support(length, force, k, rest, n_taut, n_slack, scale, l0, where):
    if n_taut < MIN_TAUT:
        raise BenchFitError(f"{where}: too few points above l0: {n_taut} of {len(length)} samples are "
                            f"longer than the fitted rest length {rest * 1e3:.1f} mm; a fit needs at least "
                            f"{MIN_TAUT}: stretch the spring further")
    if l0 is None and n_slack < MIN_SLACK:
        raise BenchFitError(f"{where}: no slack-to-taut transition: only {n_slack} of {len(length)} samples "
                            f"are at or below the fitted rest length {rest * 1e3:.1f} mm (need {MIN_SLACK}), "
                            f"so l0 would be an extrapolation; record samples with the spring slack, "
                            f"or give l0 to fit k alone")
    span = k * (length.max() - rest)
    if span < 10 * scale:
        raise BenchFitError(f"{where}: the force range above l0 ({span:.3g} N) is under 10x the noise "
                            f"({scale:.3g} N): the spring was barely stretched")


def _bootstrap_se(length, force, params, l0, scale, n, seed):
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(n):
        pick = rng.integers(0, len(length), len(length))
        fun = _residual_fn(length[pick], force[pick], l0)
        x_scale = np.array([abs(params[0]), 1e-3])[:len(params)]
        draws.append(optimize.least_squares(fun, params, loss="soft_l1", f_scale=scale, x_scale=x_scale).x)
    spread = np.std(np.array(draws), axis=0, ddof=1)
    return float(spread[0]), float(spread[1]) if l0 is None else 0.0


def _jacobian_se(length, force, params, l0, scale):
    """Textbook s^2 (J^T J)^-1 of the unweighted residuals, s the robust scale (optimistic)."""
    k, rest = _unpack(params, l0)
    taut = length > rest
    columns = [np.where(taut, length - rest, 0.0)]
    if l0 is None:
        columns.append(np.where(taut, -k, 0.0))
    jac = np.column_stack(columns)
    cov = scale ** 2 * np.linalg.pinv(jac.T @ jac)
    se = np.sqrt(np.diag(cov))
    return float(se[0]), float(se[1]) if l0 is None else 0.0


# -- files ---------------------------------------------------------------------------------

def read_bench_csv(path, spring_column: str = "spring", spring: str = ANY_SPRING) -> dict[str, tuple]:
    """{spring id: (length m, force N)} from a CSV with length and force columns (units in the header).

    With a `spring` column the rows are grouped by its value (several springs in one file);
    without, the whole file is one spring called `spring`.
    """
    frame = read_csv(path)
    columns = read_columns(path, {"length": "length", "force": "force"}, frame=frame)
    ids = text_column(path, frame, spring_column, required=False)
    if ids is None:
        return {spring: (columns["length"], columns["force"])}
    return {sid: (columns["length"][ids == sid], columns["force"][ids == sid]) for sid in dict.fromkeys(ids)}


def fit_bench_file(path, *, l0: float | None = None, spring_column: str = "spring",
                   spring: str = ANY_SPRING, seed: int = 0) -> list[SpringFit]:
    """Fit every spring of a bench CSV; refuses (BenchFitError) if any spring's data cannot support it."""
    groups = read_bench_csv(path, spring_column, spring)
    return [fit_spring(lengths, forces, l0=l0, spring=sid, source=str(path), seed=seed)
            for sid, (lengths, forces) in groups.items()]


def plot_fits(fits: list[SpringFit], path) -> Path:
    """PNG: per spring, samples with the fitted line (outliers marked) over its residuals."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axes = plt.subplots(2, len(fits), figsize=(5 * len(fits), 6), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 1]}, sharex="col")
    for col, fit in enumerate(fits):
        top, bottom = axes[0, col], axes[1, col]
        grid = np.linspace(fit.length.min(), fit.length.max(), 200)
        bad = fit.outliers
        top.plot(fit.length[~bad] * 1e3, fit.force[~bad], ".", color="tab:blue", label="samples")
        if bad.any():
            top.plot(fit.length[bad] * 1e3, fit.force[bad], "x", color="tab:red", label=f"outliers ({bad.sum()})")
        top.plot(grid * 1e3, fit.predict(grid), "-", color="black",
                 label=f"k = {fit.k:.1f} ± {fit.k_se:.1f} N/m\nl0 = {fit.l0 * 1e3:.2f} ± {fit.l0_se * 1e3:.2f} mm")
        top.axvline(fit.l0 * 1e3, color="grey", lw=0.8, ls=":")
        top.set_title(f"spring {fit.spring}")
        top.set_ylabel("force [N]")
        top.legend(loc="upper left", fontsize=8)
        bottom.axhline(0.0, color="black", lw=0.8)
        bottom.plot(fit.length[~bad] * 1e3, fit.residuals[~bad], ".", color="tab:blue")
        limit = 6 * max(fit.residual_sigma, 1e-12)
        if bad.any():  # drawn at the band's edge: the band shows the noise, not the outliers' size
            bottom.plot(fit.length[bad] * 1e3, np.clip(fit.residuals[bad], -0.95 * limit, 0.95 * limit), "x",
                        color="tab:red")
        bottom.set_ylim(-limit, limit)
        bottom.set_xlabel("spring length [mm]")
        bottom.set_ylabel("fit - data [N]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
