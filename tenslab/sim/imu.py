"""The simulated robot's IMU: orientation of the robot's body frame, and what its accelerometer reads.

The body frame is the robot file's `initial` geometry, centred on its nodes' mean: the IMU
is a rigid board at the robot's centre, turned as its nodes are (the rotation that best
maps the initial geometry's node offsets onto the present ones, Kabsch's least squares:
scipy's `Rotation.align_vectors`). World: z up (against gravity), as the plant's and the
standing scene's frames. The accelerometer reads specific force, R^T (a - g), m/s^2 in
the body frame: at rest R^T (0, 0, +9.81). docs/protocol.md, "IMU", has the wire format.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from ..relax.scene import GRAVITY, ground_frame

GRAVITY_WORLD = np.array([0.0, 0.0, -GRAVITY])  # m/s^2, as the plant's (physics/model.py)


@dataclasses.dataclass(frozen=True)
class ImuReading:
    quaternion: np.ndarray  # [4] w, x, y, z: body -> world, unit
    specific_force: np.ndarray  # [3] body frame, m/s^2 (what an accelerometer reads)


def body_rotation(robot, positions) -> Rotation:
    """The rotation body -> world that best maps the robot's initial geometry onto `positions`."""
    body = robot.initial_positions - robot.initial_positions.mean(axis=0)
    world = np.asarray(positions, float) - np.mean(positions, axis=0)
    return Rotation.align_vectors(world, body)[0]


def imu_reading(robot, positions, acceleration=np.zeros(3)) -> ImuReading:
    """The IMU of a robot whose nodes are at `positions` (world frame, z up), its centre
    accelerating at `acceleration` (m/s^2, world)."""
    rotation = body_rotation(robot, positions)
    x, y, z, w = rotation.as_quat()  # scipy's order is scalar last
    return ImuReading(np.array([w, x, y, z]), rotation.inv().apply(np.asarray(acceleration, float) - GRAVITY_WORLD))


def standing_reading(robot, positions, base) -> ImuReading:
    """The static IMU of a shape (any frame) standing on polygon `base` (the solver's twin)."""
    rotation, origin = ground_frame(positions, base)
    return imu_reading(robot, (np.asarray(positions, float) - origin) @ rotation)
