"""The plant's damped rest shape, handed out as the solver's RelaxBatch (`relax --physics mujoco`).

Drag on every rod (STATICS_DRAG_PER_KG x its mass) takes the energy out, as kinetic damping
does for the DR, and stops the free body's drift; drag changes where the plant comes to rest
no more than kinetic damping changes the DR's: at rest no velocity is left for it to act on.
"""

from __future__ import annotations

import time

import numpy as np

from ..relax.scene import FORM_FINDING, Scene
from ..relax.solver import DEFAULT_TOL, RelaxBatch
from ..relax.status import CONVERGED, MAX_ITER
from .model import PlantOptions
from .plant import Plant

STATICS_DRAG_PER_KG = 10.0  # 1/s: near the fastest settling of both robots (1.5-5 N s/m tried)
MAX_SECONDS = 60.0  # simulated seconds before a rest shape counts as not reached


def statics_options(robot, gravity=False, floor=False, rod_contact=False, **more) -> PlantOptions:
    """Plant options for a rest shape: heavy drag, frictionless floor if any."""
    return PlantOptions(gravity=gravity, floor=floor, friction=0.0, rod_contact=rod_contact,
                        drag=STATICS_DRAG_PER_KG * robot.rod_mass, **more)


def rest_shape(robot, d, x0=None, options: PlantOptions | None = None, tol: float = DEFAULT_TOL,
               max_seconds: float = MAX_SECONDS) -> RelaxBatch:
    """The plant's rest shape for actuation d [n_edges] from x0 (default: the robot's initial
    geometry), as a RelaxBatch of one (status converged when the residual force < tol N)."""
    options = statics_options(robot) if options is None else options
    t0 = time.perf_counter()
    plant = Plant(robot, d, options, x0)
    settled = plant.settle(max_seconds, force_tol=tol)
    return plant_batch(plant, settled, tol, time.perf_counter() - t0)


def plant_batch(plant: Plant, settled: bool, tol: float, seconds: float) -> RelaxBatch:
    """A plant's state in the solver's result type, so energies, JSON and tables are the solver's."""
    robot, o = plant.robot, plant.options
    steps = int(round(plant.time / o.timestep))
    one = lambda v: np.array([v])  # noqa: E731 - a batch of one
    return RelaxBatch(robot=robot, d=plant.d[None], positions=plant.positions[None], k_eff=robot.k_eff[None],
                      rest=robot.rest_lengths(plant.d)[None], rod_lengths=np.full(len(robot.rods), robot.rod_length),
                      status=one(CONVERGED if settled else MAX_ITER), iterations=one(steps), resets=one(0),
                      residual=one(plant.residual), dt=one(o.timestep), dt_bound=one(o.timestep), tol=float(tol),
                      max_iter=int(round(MAX_SECONDS / o.timestep)), seconds=seconds,
                      scene=Scene(gravity=o.gravity, ground=o.floor) if (o.gravity or o.floor) else FORM_FINDING)


__all__ = ["STATICS_DRAG_PER_KG", "plant_batch", "rest_shape", "statics_options"]
