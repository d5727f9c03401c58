"""Predictions of a stage: what the solver says the robot will look like for an actuation.

Below the model (`Model.predictor`) and the runner (which journals what it predicts);
`tenslab.runner.predict` re-exports it.

Only what the experiment's scene needs is modelled (docs/architecture.md "Model only what a scene
requires"): form-finding relaxes the shape alone (docs/paper.md eqs 3-14); the ground scene
also scores the heuristic on the policy's base polygon and predicts the quasi-static
landing sequence (tenslab.policies); the standing scene predicts the shape standing on
that base under its own weight (gravity and ground contact, tenslab.relax.scene), its
heuristic on the base, and keeps the quasi-static landing of the free shape; the dynamic
scene predicts as the ground scene and also simulates each deformation's step on the MuJoCo
plant from the policy's base (tenslab.physics.rolling, what `tenslab policy roll` does):
bases touched, rest base, rolls, distance, largest tension. Every prediction relaxes from the policy's start
geometry, so a resumed run predicts exactly what the first attempt did, and the predicted
lengths are those `tenslab relax --policy ...` prints.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .relax.options import SolverOptions


@dataclasses.dataclass
class Prediction:
    stage: str
    d: np.ndarray  # [E] m
    positions: np.ndarray  # [N, 3] m, the solver's frame
    lengths: np.ndarray  # [E] m
    tensions: np.ndarray  # [E] N
    converged: bool
    message: str
    heuristic: float | None = None  # m, ground scene
    base: tuple | None = None  # node indices of the base polygon (ground scene)
    axis: tuple | None = None
    landing: dict | None = None  # labels: polygons, kinds, axes, margins, at_rest, message
    dynamic: dict | None = None  # dynamic scene, deformation: the step on the plant (Roll.summary, labels) + settings

    def record(self) -> dict:
        """The prediction as a journal record's fields (JSON, SI)."""
        return {"stage": self.stage, "d_m": self.d.tolist(), "positions_m": self.positions.tolist(),
                "lengths_m": self.lengths.tolist(), "tensions_N": self.tensions.tolist(),
                "converged": self.converged, "message": self.message, "heuristic_m": self.heuristic,
                "base": list(self.base) if self.base else None, "axis": list(self.axis) if self.axis else None,
                "landing": self.landing, **({"dynamic": self.dynamic} if self.dynamic is not None else {})}


class Predictor:
    """Predicts stages for one robot and scene with fixed solver settings."""

    def __init__(self, robot, scene: str = "form-finding", numbering: str | None = None, true_actuation=None,
                 options: SolverOptions | None = None, roll=None):
        """true_actuation: commanded d -> the actuators' true lengths (a calibration's zero
        offsets and gains, `Experiment.true_actuation`); default: the commanded lengths.
        options: the relaxations' SolverOptions (default balanced). roll: the dynamic scene's
        RollSettings (default: tenslab policy roll's)."""
        self.robot, self.scene, self.numbering, self.options = robot, scene, numbering, options
        self.roll = roll
        self.true_actuation = true_actuation or (lambda d: d)

    def predict(self, stage: str, policy, d) -> Prediction:
        d = np.asarray(d, dtype=float)
        if self.scene == "ground":
            return self._on_ground(stage, policy, d)
        if self.scene == "standing":
            return self._standing(stage, policy, d)
        if self.scene == "dynamic":
            return self._dynamic(stage, policy, d)
        from .relax import relax
        result = relax(self.robot, self.true_actuation(d), policy.start_positions, options=self.options)[0]
        return self._prediction(stage, d, result)

    def _prediction(self, stage, d, result, **ground) -> Prediction:
        """d: the commanded actuation (the solver saw its true lengths)."""
        return Prediction(stage, d, result.positions.copy(), result.lengths.copy(), result.tensions.copy(),
                          result.converged, result.message, **ground)

    def _on_ground(self, stage, policy, d) -> Prediction:
        from .policies.replay import replay
        rep = replay(dataclasses.replace(policy, d=self.true_actuation(d), robot=self.robot), self.options)
        landing = rep.landing
        labels = self._labels
        ground = {"heuristic": rep.value, "base": rep.heuristic.base(0), "axis": rep.heuristic.axis(0),
                  "landing": {"polygons": [labels(p) for p in landing.polygons], "kinds": list(landing.kinds),
                              "axes": [labels(a) for a in landing.axes], "margins": list(landing.margins),
                              "at_rest": landing.at_rest, "message": landing.message}}
        return self._prediction(stage, d, rep.result, **ground)

    def _standing(self, stage, policy, d) -> Prediction:
        """The ground prediction, with the shape (and its heuristic) standing under its weight."""
        from .policies.heuristic import candidates, evaluate
        from .relax import relax
        from .relax.scene import Scene, place_on
        free = self._on_ground(stage, policy, d)
        start = place_on(free.positions, free.base)
        result = relax(self.robot, self.true_actuation(d), start, scene=Scene(gravity=True, ground=True),
                       options=self.options)[0]
        cand = candidates(self.robot, None, free.base, free.axis)
        heuristic = float(evaluate(result.positions[None], cand, np.array([result.converged])).value[0])
        return self._prediction(stage, d, result, heuristic=heuristic, base=free.base, axis=free.axis,
                                landing=free.landing)

    def _dynamic(self, stage, policy, d) -> Prediction:
        """The ground prediction; a deformation's step also simulated on the plant (the rest and
        recovery stages stand on the neutral: nothing to roll)."""
        prediction = self._on_ground(stage, policy, d)
        if stage != "deformation":
            return prediction
        from .physics.rolling import RollSettings
        settings = self.roll or RollSettings()
        simulated = dataclasses.replace(policy, d=self.true_actuation(d), robot=self.robot)
        result = settings.roll(simulated, policy.base or prediction.base)
        # the nodes each roll went over: those two bases in turn share
        axes = [self._labels(sorted(set(a) & set(b))) for a, b in zip(result.bases, result.bases[1:])]
        prediction.dynamic = {**settings.record(), **result.summary(self.robot, self._labels), "axes": axes}
        return prediction

    def _labels(self, nodes) -> list[int]:
        return [self.robot.label(int(v), self.numbering) for v in nodes]
