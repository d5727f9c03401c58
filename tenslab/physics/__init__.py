"""The physical plant: a robot file as a MuJoCo model (rods, tendons, floor, gravity, contact).

The plant is physics that a simulated robot, a CLI command (`tenslab policy roll`,
`tenslab relax --physics mujoco`) and an experiment all use, so it lives beside the solver
rather than inside sim/ (docs/architecture.md). MuJoCo is imported on first use.
"""

from .model import DEFAULT_INTEGRATOR, DEFAULT_TIMESTEP, PlantOptions
from .plant import Plant

__all__ = ["DEFAULT_INTEGRATOR", "DEFAULT_TIMESTEP", "Plant", "PlantOptions"]
