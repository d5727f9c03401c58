"""Solver options: how far each relaxation goes, as one frozen value passed down whole.

    >>> SolverOptions.preset("fast")                    # tol 1e-3 N
    >>> SolverOptions.resolve("precise", max_iter=5000) # a preset with an explicit override

They are resolved once, where the user speaks (a CLI flag, an experiment file, a function
argument), and the same object reaches every relaxation below. The presets' numbers come
from benchmarks/speed_accuracy.py (docs/solver-accuracy.md holds the measured table): the
tolerance is the largest residual force on any node at convergence (docs/paper.md eq 14's
equilibrium, to within tol).
"""

from __future__ import annotations

import dataclasses
import operator

from ..errors import InvalidValue

DEFAULT_TOL = 1e-6  # N, largest residual force on any node
DEFAULT_MAX_ITER = 20_000

PRESETS = {
    "fast": (1e-3, DEFAULT_MAX_ITER),
    "balanced": (DEFAULT_TOL, DEFAULT_MAX_ITER),
    "precise": (1e-9, 100_000),
}
DEFAULT_PRESET = "balanced"
# The in-robot fit differentiates equilibria (calibration/sensitivity.py): it needs them precise.
CALIBRATION_PRESET = "precise"


class SolverOptionsError(InvalidValue):
    """A solver option out of range; `option` names it ("tol", "max_iter" or "accuracy")."""

    def __init__(self, option: str, message: str):
        super().__init__(message)
        self.option = option


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """tol: largest residual force on any node at convergence, N; max_iter: iteration budget.

    accuracy: the preset these came from, as the user named it (None: not named; the run
    manifest records it)."""

    tol: float = DEFAULT_TOL
    max_iter: int = DEFAULT_MAX_ITER
    accuracy: str | None = None

    def __post_init__(self):
        if not self.tol > 0:
            raise SolverOptionsError("tol", f"tol must be a positive force in N, got {self.tol}")
        try:
            max_iter = operator.index(self.max_iter)
        except TypeError:
            raise SolverOptionsError("max_iter", f"max_iter must be an integer, got {self.max_iter!r}") from None
        if max_iter < 1:
            raise SolverOptionsError("max_iter", f"max_iter must be at least 1, got {self.max_iter}")
        object.__setattr__(self, "tol", float(self.tol))
        object.__setattr__(self, "max_iter", max_iter)

    @classmethod
    def preset(cls, name: str) -> "SolverOptions":
        """One of PRESETS by name: "fast", "balanced" or "precise"."""
        return cls.resolve(name)

    @classmethod
    def resolve(cls, accuracy: str | None = None, tol: float | None = None,
                max_iter: int | None = None) -> "SolverOptions":
        """The preset `accuracy` (default balanced, recorded as None) with explicit values
        taking precedence: the one place a preset name becomes numbers."""
        name = accuracy or DEFAULT_PRESET
        if name not in PRESETS:
            raise SolverOptionsError("accuracy", f"unknown accuracy {name!r} (choose from {', '.join(PRESETS)})")
        preset_tol, preset_max_iter = PRESETS[name]
        return cls(preset_tol if tol is None else tol, preset_max_iter if max_iter is None else max_iter, accuracy)

    def replace(self, **changes) -> "SolverOptions":
        return dataclasses.replace(self, **changes)

    def for_report(self) -> "SolverOptions":
        """The options a search's answer is reported (replayed) at: a fast search's at balanced,
        so that it compares with `policy show`; any other options (a given tol too) as they are."""
        if self == SolverOptions.resolve("fast", max_iter=self.max_iter):  # fast, and no tol of its own
            return SolverOptions.resolve("balanced", max_iter=self.max_iter)
        return self

    def manifest(self) -> dict:
        """What a run manifest records (and `resume` reads back)."""
        return {"accuracy": self.accuracy, "tol": self.tol, "max_iter": self.max_iter}

    @classmethod
    def from_manifest(cls, entry: dict) -> "SolverOptions":
        return cls(entry["tol"], entry["max_iter"], entry.get("accuracy"))
