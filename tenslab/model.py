"""`Model`: one robot as tenslab predicts it, built once where the user speaks.

    >>> model = Model.load("six-rod")                                   # nominal springs
    >>> model = Model.load("six-rod", calibration="cal.toml", options=SolverOptions.preset("precise"))
    >>> model.relax(model.robot.d_neutral).lengths
    >>> model.replay("table2-mgmc-co").value                            # a policy's heuristic, m

A model holds the robot as its file describes it, an optional calibration (bench or
in-robot), the scene the runner predicts in, and the solver options; everything that
predicts (the CLI, experiments, the runner, calibration) builds one of these and asks it.

A calibration changes two things (docs/calibration.md): the springs the solver relaxes
with (`physical`: the calibration's, for *true* actuator lengths), and, for an in-robot
calibration, the map from the lengths a nominal driver commands to the true ones
(`true_actuation`: zero offsets and gains). Policies are commanded as written, so a policy
at the end of an actuator's range stays runnable after calibration.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .relax.options import SolverOptions

if TYPE_CHECKING:
    from .calibration.files import Calibration
    from .physics.rolling import RollSettings
    from .robots.model import Robot

@dataclasses.dataclass(frozen=True, eq=False)
class Model:
    robot: Robot  # nominal: as its file describes it (policies name it)
    calibration: Calibration | None = None
    scene: str = "form-finding"
    options: SolverOptions = SolverOptions()
    numbering: str | None = None  # labels in what the model prints and reads (None: the robot's own)
    roll: RollSettings | None = None  # the dynamic scene's simulated step (None: tenslab policy roll's defaults)

    @classmethod
    def load(cls, robot, *, calibration=None, scene: str = "form-finding", options: SolverOptions | None = None,
             numbering: str | None = None, roll: RollSettings | None = None) -> "Model":
        """A model from a robot (a Robot, shipped name or .toml path) and a calibration (a
        Calibration or a calibration file path); errors name the file and key. roll: how the
        "dynamic" scene simulates a step (tenslab.physics.rolling.RollSettings)."""
        from .errors import InvalidValue
        from .experiments.schema import SCENES
        from .robots import Robot, load_robot
        robot = robot if isinstance(robot, Robot) else load_robot(robot)
        if calibration is not None:  # (calibration.files, hashlib and all, only when there is one)
            from .calibration.files import Calibration, load_calibration
            calibration = calibration if isinstance(calibration, Calibration) else load_calibration(calibration)
        if scene not in SCENES:
            raise InvalidValue(f"unknown scene {scene!r} (choose from {', '.join(SCENES)})")
        model = cls(robot, calibration, scene, options or SolverOptions(), numbering, roll)
        model.physical  # noqa: B018 (a property with a check:) a calibration that does not fit the robot fails here, not mid-run
        return model

    def replace(self, **changes) -> "Model":
        """The same model with other fields (e.g. options=SolverOptions.preset("fast"))."""
        return dataclasses.replace(self, **changes)

    # -- what a calibration changes -----------------------------------------------------
    @functools.cached_property
    def physical(self):
        """The robot with the calibration's springs (the robot itself without one)."""
        if self.calibration is None:
            return self.robot
        from .calibration.files import apply_calibration
        return apply_calibration(self.robot, self.calibration)

    @property
    def in_robot(self) -> bool:
        return self.calibration is not None and self.calibration.kind == "in-robot"

    def true_actuation(self, d) -> np.ndarray:
        """True actuator lengths for lengths commanded through nominal conversions (in-robot
        calibration: zero offsets and gains); without one, the commanded lengths."""
        if not self.in_robot:
            return np.asarray(d, float)
        from .calibration.files import true_actuation
        return true_actuation(self.calibration, self.robot, d)

    @property
    def true_actuation_map(self):
        """`true_actuation` where a calibration changes lengths, else None (nothing to map)."""
        return self.true_actuation if self.in_robot else None

    def manifest_entry(self, path_as_given=None) -> dict | None:
        """What a run manifest records about the calibration (None without one)."""
        if self.calibration is None:
            return None
        from .calibration.files import manifest_entry
        return manifest_entry(self.calibration) | {"file": str(path_as_given or self.calibration.path)}

    def driver_calibrations(self) -> list | None:
        """The drivers' per-edge conversions of an in-robot calibration (lengths commanded are
        then true lengths), or None when it has none."""
        if self.calibration is None:
            return None
        from .calibration.files import driver_calibrations
        return driver_calibrations(self.calibration, self.robot)

    def prior(self):
        """What the in-robot fit assumes before it sees data: a bench calibration's springs, or nominal."""
        from .calibration.files import bench_prior
        from .calibration.fit import nominal_prior
        return nominal_prior(self.robot) if self.calibration is None else bench_prior(self.robot, self.calibration)

    # -- predicting ---------------------------------------------------------------------
    def relax(self, d, x0=None, *, commanded: bool = False, physics: str = "relax", **solver_terms):
        """Relax the physical robot for actuation d ([E] or [B, E], m): a RelaxBatch.

        commanded: d was commanded through nominal conversions (true_actuation applies).
        physics: "relax" (the DR solver) or "mujoco" (the plant's damped zero-gravity rest
        shape, one actuation, to the options' force tolerance).
        solver_terms: relax()'s other keywords (scene=, k_eff=, l0_sum=, dt=, ...)."""
        d = self.true_actuation(d) if commanded else d
        if physics == "mujoco":
            from .physics.statics import rest_shape, statics_options
            scene = solver_terms.get("scene")  # the plant models rod contact itself: on when the scene asks for it
            options = statics_options(self.physical, rod_contact=bool(getattr(scene, "rod_contact", False)))
            return rest_shape(self.physical, d, x0, options, tol=self.options.tol)
        if physics != "relax":
            from .errors import InvalidValue
            raise InvalidValue(f"physics {physics!r} is not one of relax, mujoco")
        from .relax import relax
        return relax(self.physical, d, x0, options=self.options, **solver_terms)

    def policy(self, name_or_path):
        """A policy file (shipped name or path) for this robot."""
        from .policies import load_policy
        return load_policy(name_or_path, self.robot)

    def replay(self, policy):
        """A policy (a Policy, or a shipped name or path) relaxed on the physical robot and
        scored on its base: a tenslab.policies.replay.Replay."""
        from .policies.replay import replay
        policy = self.policy(policy) if isinstance(policy, (str, Path)) else policy
        return replay(dataclasses.replace(policy, robot=self.physical), self.options)

    @functools.cached_property
    def predictor(self):
        """The runner's Predictor for this model's scene (predicted stages, with landing)."""
        from .runner.predict import Predictor
        return Predictor(self.physical, self.scene, self.numbering, self.true_actuation_map, self.options, self.roll)

    def predict(self, stage: str, policy, d):
        """What the robot is predicted to look like at a stage of a run for commanded d."""
        return self.predictor.predict(stage, policy, d)

    def heuristic(self, positions, step: str | None = None, base=None, axis=None):
        """PAPER.md's heuristic of shapes [B, N, 3] (or [N, 3]) on a base (default: every
        polygon of the step's base type): a tenslab.policies.heuristic.Heuristic."""
        from .policies.heuristic import candidates, evaluate
        positions = np.asarray(positions, float)
        positions = positions[None] if positions.ndim == 2 else positions
        return evaluate(positions, candidates(self.physical, step, base, axis, self.numbering))

    def greedy(self, step: str, **search):
        """Greedy search for a `step` policy on this model (tenslab.policies.greedy.greedy)."""
        from .policies.greedy import greedy
        return greedy(self.physical, step, options=self.options, numbering=self.numbering, **search)

    def mgmc(self, step: str, **search):
        """MGMC search for a `step` policy on this model (tenslab.policies.mgmc.mgmc)."""
        from .policies.mgmc import mgmc
        return mgmc(self.physical, step, options=self.options, numbering=self.numbering, **search)

    def __repr__(self) -> str:
        cal = f", calibration {Path(self.calibration.path).name}" if self.calibration is not None else ""
        return (f"<Model {self.robot.name}{cal}, scene {self.scene}, tol {self.options.tol:g} N, "
                f"max_iter {self.options.max_iter}>")
