"""Accuracy presets: what `--accuracy fast|balanced|precise` means for the solver.

The numbers come from benchmarks/speed_accuracy.py (docs/solver-accuracy.md holds the
measured table): the tolerance is the largest residual force on any node at convergence.
"""

from __future__ import annotations

from ..errors import TenslabError
from .solver import DEFAULT_MAX_ITER

ACCURACY = {
    "fast": {"tol": 1e-3, "max_iter": DEFAULT_MAX_ITER},
    "balanced": {"tol": 1e-6, "max_iter": DEFAULT_MAX_ITER},
    "precise": {"tol": 1e-9, "max_iter": 100_000},
}
DEFAULT_ACCURACY = "balanced"


def solver_options(accuracy: str | None = None, tol: float | None = None, max_iter: int | None = None) -> dict:
    """tol and max_iter for a preset, with explicit values taking precedence."""
    name = accuracy or DEFAULT_ACCURACY
    if name not in ACCURACY:
        raise TenslabError(f"unknown accuracy {name!r} (choose from {', '.join(ACCURACY)})")
    options = dict(ACCURACY[name])
    if tol is not None:
        if not tol > 0:
            raise TenslabError(f"--tol must be a positive force in N, got {tol}")
        options["tol"] = tol
    if max_iter is not None:
        if max_iter < 1:
            raise TenslabError(f"--max-iter must be at least 1, got {max_iter}")
        options["max_iter"] = max_iter
    return options
