"""Design sweeps: many robot designs x many searches, run as Dask tasks (docs/sweeps.md).

    >>> from tenslab.sweeps import load_sweep, run_sweep
    >>> sweep = load_sweep("stiffness")            # a shipped example, or a sweep .toml file
    >>> run_sweep(sweep, "out/stiffness")          # in this process; client=Client(...) for Dask
"""

from .run import read_rows, run_sweep
from .spec import Sweep, SweepFileError, load_sweep, shipped_sweeps

__all__ = ["Sweep", "SweepFileError", "load_sweep", "read_rows", "run_sweep", "shipped_sweeps"]
