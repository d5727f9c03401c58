"""The bundled relaxation solver: kinetic-damping dynamic relaxation, batched, no I/O."""

from .solver import DEFAULT_MAX_ITER, DEFAULT_TOL, RelaxBatch, RelaxResult, relax, stable_time_step

__all__ = ["DEFAULT_MAX_ITER", "DEFAULT_TOL", "RelaxBatch", "RelaxResult", "relax", "stable_time_step"]
