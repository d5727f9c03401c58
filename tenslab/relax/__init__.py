"""The bundled relaxation solver: kinetic-damping dynamic relaxation, batched, no I/O.

    >>> from tenslab.relax import relax, SolverOptions
    >>> batch = relax(robot, d, options=SolverOptions.preset("precise"))
"""

from .._lazy import lazy_exports

_EXPORTS = {
    "DEFAULT_MAX_ITER": ".options", "DEFAULT_TOL": ".options", "PRESETS": ".options", "SolverOptions": ".options",
    "SolverOptionsError": ".options", "Scene": ".scene", "FORM_FINDING": ".scene", "RelaxBatch": ".solver",
    "RelaxResult": ".solver", "relax": ".solver", "stable_time_step": ".solver",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
__all__ = sorted(_EXPORTS)
