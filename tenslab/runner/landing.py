"""What a step was predicted to land on, against the stance the robot reached (issue 21).

After every deformation the executor writes a `landing` record (runner/records.py): the
polygon the prediction says the step comes to rest on, and the polygon the robot stands on
once the stage has settled, read from the robot itself:

* **ground contacts** (STAT `gnd=`, runner/track.py): the robot's polygon with the most
  nodes down (3 of a rectangle's 4 count: a deformed rectangle may stand on three);
* else the **IMU**: the accelerometer's "up" at rest, turned from the IMU's body frame into
  the predicted shape (the rotation that maps the robot's initial geometry onto it, as the
  simulated IMU's own frame, sim/imu.py), picks the outer polygon whose outward normal points
  most nearly down. A step that did not deform the shape much is read well; a face the
  deformed shape made (not one of the robot's polygons) cannot be named this way.

What the prediction says (`predicted_by`): in the dynamic scene, where the plant's roll comes
to rest ("plant"); in the ground and standing scenes, the quasi-static landing's last
polygon when it comes to rest ("quasi-static"); otherwise (form-finding) the policy file's
`landing` ("file"), checked only against ground contacts (below). `agrees` is None when
either side is unknown.
"""

from __future__ import annotations

import numpy as np

from ..policies.polygons import stands_on


def predicted_landing(prediction, policy, robot, numbering) -> tuple[list[int] | None, str | None]:
    """(polygon in labels, what said so) for a deformation's Prediction (None, None: nothing predicted)."""
    roll = prediction.dynamic
    if roll is not None and roll.get("rest_base") is not None:
        return list(roll["rest_base"]), "plant"
    quasi = prediction.landing
    if quasi is not None and quasi.get("at_rest") and quasi.get("polygons"):
        return list(quasi["polygons"][-1]), "quasi-static"
    if getattr(policy, "landing", None) is not None:
        return [robot.label(int(n), numbering) for n in policy.landing], "file"
    return None, None


def facing_down(robot, positions, specific_force) -> tuple[int, ...] | None:
    """The outer polygon of the shape `positions` ([N, 3], any frame) that faces the floor, for
    an IMU reading `specific_force` (body frame, m/s^2; at rest it points up). None if the
    reading has no direction."""
    from ..sim.imu import body_rotation
    f = np.asarray(specific_force, dtype=float)
    norm = float(np.linalg.norm(f))
    if not np.isfinite(norm) or norm < 1e-6:
        return None
    x = np.asarray(positions, dtype=float)
    down = -body_rotation(robot, x).apply(f / norm)  # in the shape's frame
    centre = x.mean(axis=0)
    best, score = None, -np.inf
    for polygon in (p for group in robot.polygons.values() for p in group):
        poly = x[list(polygon)]
        normal = np.cross(poly, np.roll(poly, -1, axis=0)).sum(axis=0)  # Newell's, as ground_frame
        normal /= np.linalg.norm(normal)
        if np.dot(poly.mean(axis=0) - centre, normal) < 0:
            normal = -normal  # outward
        value = float(np.dot(normal, down))
        if value > score:
            best, score = tuple(int(n) for n in polygon), value
    return best


def reached(robot, track, positions, imu) -> tuple[tuple[int, ...] | None, str | None]:
    """(polygon or nodes down, node indices; how it was read) the robot stands on now."""
    if track.stances:
        return track.base, "ground contacts"
    if imu is not None:
        return facing_down(robot, positions, imu.specific_force), "imu"
    return None, None


def landing_fields(robot, numbering, prediction, policy, track, imu) -> dict | None:
    """A `landing` record's fields (but unit/stage/part/policy), or None when the robot told nothing."""
    predicted, by = predicted_landing(prediction, policy, robot, numbering)
    nodes, how = reached(robot, track, prediction.positions, imu)
    if nodes is None or (by == "file" and how == "imu"):
        # The form-finding scene models no floor: the file's landing is checked only against
        # feet the robot reports down. Its IMU alone names the face down of the predicted
        # shape turned by the IMU's frame, and the relax twin's IMU stands the shape on the
        # robot's first polygon whatever the run's base (sim/twin.py): no landing to check.
        return None
    names = [robot.label(int(n), numbering) for n in nodes]
    predicted_nodes = None if predicted is None else [robot.node(int(n), numbering) for n in predicted]
    agrees = None if predicted_nodes is None else _same_stance(robot, predicted_nodes, nodes, how)
    kind = robot.polygon_type(nodes) or "face"
    predicted_kind = None if predicted_nodes is None else robot.polygon_type(predicted_nodes) or "face"
    if agrees is None:
        text = f"reached the {kind} {names} ({how}); nothing predicted where it lands"
    elif agrees:
        text = f"landed on the {kind} {names} as predicted ({by}; read from the {how})"
    else:
        text = (f"landed on the {kind} {names} ({how}), the prediction ({by}) says the "
                f"{predicted_kind} {predicted}")
    return {"predicted": predicted, "predicted_kind": predicted_kind, "predicted_by": by, "reached": names,
            "reached_kind": kind, "reached_by": how, "agrees": agrees, "text": text}


def _same_stance(robot, predicted, nodes, how) -> bool:
    """Does the reached stance (a polygon, or nodes down that make none) stand on `predicted`?"""
    if set(predicted) == set(nodes):
        return True
    return how != "imu" and robot.polygon_type(nodes) is None and stands_on(predicted, nodes)
