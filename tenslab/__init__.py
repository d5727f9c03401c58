"""tenslab: the lab companion for cable-driven spherical tensegrity robots.

    >>> import tenslab
    >>> model = tenslab.Model.load("six-rod")              # robot (+ calibration), scene, solver options
    >>> model.relax(model.robot.d_neutral).lengths         # docs/paper.md eqs 3-14, SI units (tenslab.relax.relax)
    >>> model.replay("table2-mgmc-co").value               # a Table 2 policy's heuristic, m
    >>> driver = tenslab.connect("sim://six-rod")          # the robot, or its simulation
    >>> outcome = tenslab.start_run(tenslab.load_experiment("table3"), runs_dir="runs")

Everything below is imported on first use, so `import tenslab` is cheap. The worked
session is docs/python.md; every error raised on purpose is a `TenslabError`.
"""

__version__ = "0.1.0"

from ._lazy import lazy_exports  # noqa: E402

_EXPORTS = {
    # the model and its solver
    "Model": ".model", "SolverOptions": ".relax.options", "PRESETS": ".relax.options", "Scene": ".relax.scene",
    "RelaxBatch": ".relax.solver", "RelaxResult": ".relax.solver",
    # robots and policies
    "Robot": ".robots.model", "load_robot": ".robots", "shipped_robots": ".robots",
    "Policy": ".policies.files", "load_policy": ".policies.files", "shipped_policies": ".policies.files",
    "write_policy": ".policies.files", "replay": ".policies.replay", "Replay": ".policies.replay",
    "greedy": ".policies.greedy", "mgmc": ".policies.mgmc", "primitive": ".policies.primitives",
    # the robot, real or simulated
    "connect": ".drivers.robot", "RobotDriver": ".drivers.robot", "Link": ".drivers.link",
    # experiments and runs
    "Experiment": ".experiments.loader", "load_experiment": ".experiments.loader",
    "shipped_experiments": ".experiments.loader", "start_run": ".runner.session:start",
    "resume_run": ".runner.session:resume", "dry_run": ".runner.session", "RunFolder": ".runner.store",
    # calibration
    "Calibration": ".calibration.files", "load_calibration": ".calibration.files",
    "build_schedule": ".calibration.schedule", "record": ".calibration.record",
    "DriverMeasurer": ".calibration.record", "load_recording": ".calibration.record",
    "fit_recording": ".calibration.fit", "fit_spring": ".calibration.bench",
    # errors
    "TenslabError": ".errors", "InvalidValue": ".errors", "DriverError": ".drivers.errors",
    "LinkError": ".drivers.errors", "RunStopped": ".runner.stops",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
__all__ = ["__version__", *sorted(_EXPORTS)]
