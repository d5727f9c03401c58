"""The plan of a run: a generator of messages, separate from the machinery that carries them out.

In the manner of Bluesky's plans, `plan(experiment)` yields `Msg`s (begin a step, predict,
command, settle, measure, compare, note an event, end a step) and receives each message's
result back through `send`, e.g. the prediction it asked for. An executor
(`runner.executor`) runs the messages against a robot, or against the solver alone (a
dry run); the plan itself never touches a port, a file or the terminal.

A step goes through the paper's stages (docs/paper.md "Steps"): at rest, deformation, rotation,
strike, recovery. Rotation and strike are predicted events of the ground scene (the
quasi-static landing sequence); nothing is commanded in them. A chain (e.g. CO then OC)
deforms once per policy, each into the next, then recovers once. In the dynamic scene the
rotations and strikes are those of the step simulated on the plant (the quasi-static landing
is kept in the prediction and shown beside it in the report).
"""

from __future__ import annotations

import dataclasses
import enum
from typing import TYPE_CHECKING, Iterator

from ..experiments.loader import Experiment, Unit
from ..experiments.schema import GROUND_SCENES

if TYPE_CHECKING:
    import numpy as np

    from ..policies.files import Policy


SKIPPED = "skipped"  # the executor's answer to a deformation's PREDICT it skips (faults.on_wrong_base = "skip")


class MsgKind(enum.StrEnum):
    """What a message asks the executor to do (each has one handler in runner/executor.py)."""
    BEGIN = "begin"
    PREDICT = "predict"
    COMMAND = "command"
    SETTLE = "settle"
    MEASURE = "measure"
    COMPARE = "compare"
    EVENT = "event"
    END = "end"


@dataclasses.dataclass(frozen=True)
class Msg:
    kind: MsgKind
    unit: Unit
    stage: str | None = None
    part: int = 0  # 1-based policy of the unit's chain; 0: not a part (rest, recovery)
    policy: Policy | None = None  # the policy the stage's actuation comes from
    d: np.ndarray | None = None  # actuation [E], m (predict, command)
    ramp_speed: float | None = None
    text: str = ""  # event: what happened
    data: dict = dataclasses.field(default_factory=dict)


def plan(experiment: Experiment, done: frozenset[str] = frozenset()) -> Iterator[Msg]:
    """Every step of the experiment not in `done` (unit keys, for a resumed run)."""
    at_rest = None  # unknown until the first step brings the robot to its neutral
    for unit in experiment.units:
        if unit.key in done:
            at_rest = None  # whatever state a finished step left, the next one starts from scratch
            continue
        yield Msg(MsgKind.BEGIN, unit)
        first = unit.parts[0]
        if at_rest is not False:  # false only straight after a step that did not recover
            yield from _hold(unit, "rest", first, first.neutral_d)
        for n, policy in enumerate(unit.parts, start=1):
            prediction = yield from _hold(unit, "deformation", policy, policy.d, part=n)
            if experiment.scene in GROUND_SCENES:
                yield from _tipping(unit, n, policy, prediction)
        if unit.recover:
            last = unit.parts[-1]
            yield from _hold(unit, "recovery", last, last.neutral_d)
        at_rest = unit.recover
        yield Msg(MsgKind.END, unit)


def _hold(unit, stage, policy, d, part=0):
    """Predict, command, settle, measure and compare one actuation; returns the prediction
    (None: the executor skips this policy, the robot already being past it)."""
    prediction = yield Msg(MsgKind.PREDICT, unit, stage, part, policy, d)
    if prediction is SKIPPED:
        return None
    yield Msg(MsgKind.COMMAND, unit, stage, part, policy, d, ramp_speed=unit.ramp_speed)
    yield Msg(MsgKind.SETTLE, unit, stage, part, policy, d)
    yield Msg(MsgKind.MEASURE, unit, stage, part, policy, d)
    yield Msg(MsgKind.COMPARE, unit, stage, part, policy, d)
    return prediction


def _tipping(unit, part, policy, prediction):
    """The rotation and strike the ground scene predicts after a deformation (events only)."""
    if prediction is None or prediction.landing is None:
        return
    if prediction.dynamic is not None:
        yield from _rolling(unit, part, policy, prediction.dynamic)
        return
    landing = prediction.landing
    for n, axis in enumerate(landing["axes"]):
        yield Msg(MsgKind.EVENT, unit, "rotation", part, policy,
                  text=f"rotates about edge {axis} (GCoM {landing['margins'][n] * 100:+.2f} cm from it)",
                  data={"axis": axis, "margin_m": landing["margins"][n]})
        yield Msg(MsgKind.EVENT, unit, "strike", part, policy,
                  text=f"lands on the {landing['kinds'][n + 1]} {landing['polygons'][n + 1]}",
                  data={"polygon": landing["polygons"][n + 1], "kind": landing["kinds"][n + 1]})
    if not landing["axes"]:
        yield Msg(MsgKind.EVENT, unit, "rotation", part, policy, text="does not tip: the GCoM stays inside the base",
                  data={"margin_m": landing["margins"][0]})


def _rolling(unit, part, policy, roll):
    """The rotations and strikes of the step simulated on the plant (Prediction.dynamic)."""
    data = {"model": "dynamic"}
    for n, axis in enumerate(roll["axes"]):
        over = f"edge {axis}" if len(axis) == 2 else f"nodes {axis}"  # one node: it went over a vertex
        yield Msg(MsgKind.EVENT, unit, "rotation", part, policy, text=f"on the plant: rolls over {over}",
                  data=data | {"axis": axis})
        yield Msg(MsgKind.EVENT, unit, "strike", part, policy,
                  text=f"on the plant: lands on the {roll['base_kinds'][n + 1]} {roll['bases'][n + 1]}",
                  data=data | {"polygon": roll["bases"][n + 1], "kind": roll["base_kinds"][n + 1]})
    if not roll["axes"]:
        yield Msg(MsgKind.EVENT, unit, "rotation", part, policy, text="on the plant: does not tip", data=data)
    if roll["at_rest"]:
        text = f"on the plant: comes to rest on {roll['rest_base']}"
    else:
        text = f"on the plant: not at rest after {roll['settle_s']:g} s (on the floor: {roll['final_contact']})"
    yield Msg(MsgKind.EVENT, unit, "strike", part, policy, text=text,
              data=data | {"rest_base": roll["rest_base"], "at_rest": roll["at_rest"]})
