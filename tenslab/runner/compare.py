"""Predicted against measured, as the paper's Table 3 compares them (docs/paper.md "Validation on hardware (Table 3)")."""

from __future__ import annotations

import numpy as np


def error_percent(measured, predicted) -> np.ndarray:
    """|measured - predicted| / predicted x 100 per edge; NaN where an edge was not measured."""
    measured, predicted = np.asarray(measured, dtype=float), np.asarray(predicted, dtype=float)
    return np.abs(measured - predicted) / predicted * 100.0


def summary(errors) -> dict:
    """max, mean and rms of the finite errors (%), and how many edges they cover."""
    e = np.asarray(errors, dtype=float)
    e = e[np.isfinite(e)]
    if not len(e):
        return {"n_edges": 0, "max_percent": None, "mean_percent": None, "rms_percent": None}
    return {"n_edges": int(len(e)), "max_percent": float(e.max()), "mean_percent": float(e.mean()),
            "rms_percent": float(np.sqrt(np.mean(e ** 2)))}
