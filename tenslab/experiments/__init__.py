"""Experiment definitions (files) and their schema; shipped data of the paper's experiments.

    >>> from tenslab.experiments import load_experiment
    >>> experiment = load_experiment("table3")      # or a path to an experiment .toml
"""

from pathlib import Path

from .._lazy import lazy_exports

DATA = Path(__file__).parent / "data"

_EXPORTS = {
    "Experiment": ".loader", "load_experiment": ".loader", "shipped_experiments": ".loader",
    "experiment_from_text": ".loader", "ExperimentFileError": ".schema",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
__all__ = ["DATA", *sorted(_EXPORTS)]
