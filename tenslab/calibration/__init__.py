"""Calibration: bench spring fits, the in-robot fit, calibration files (docs/calibration.md).

    >>> from tenslab.calibration import build_schedule, DriverMeasurer, fit_recording
    >>> from tenslab.calibration.record import record     # (also tenslab.record)

`record` is not exported here: the module of that name would shadow it.
"""

from .._lazy import lazy_exports

_EXPORTS = {
    "fit_spring": ".bench", "fit_bench_file": ".bench", "SpringFit": ".bench", "BenchFitError": ".bench",
    "build_schedule": ".schedule", "Schedule": ".schedule",
    "Recording": ".record", "DriverMeasurer": ".record", "load_recording": ".record",
    "fit_recording": ".fit", "InRobotFit": ".fit", "InRobotFitError": ".fit_errors", "Prior": ".layout",
    "Calibration": ".files", "CalibrationFileError": ".files", "load_calibration": ".files",
    "save_calibration": ".files", "in_robot_document": ".files", "bench_document": ".files",
    "apply_calibration": ".files", "true_actuation": ".files", "driver_calibrations": ".files",
    "SolverMeasurer": ".synthetic", "hidden_parameters": ".synthetic",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
__all__ = sorted(_EXPORTS)
