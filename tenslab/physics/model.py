"""The MJCF model of any robot file: capsule rods, tension-only tendons, floor, gravity.

Nothing here is written per robot: the bodies, sites and tendons come from the robot's rods
and edges, so a lab's own robot file gets a plant too.

* A rod is a capsule (radius `robot.rod_radius`, mass `robot.rod_mass`, length
  `robot.rod_length` between its end nodes) on a free joint; its end nodes are two sites.
* An edge is one spatial tendon between the sites of its nodes carrying the series springs
  of that edge: stiffness k_eff = 1 / sum(1/k_s) and slack length d + sum(l0_s) (each
  spring's own k and l0, docs/robot-format.md), so its tension is k_eff max(L - rest, 0),
  docs/paper.md eq 9 with eq 10 or 11. MuJoCo's dead band `springlength="0 rest"` makes the
  tendon tension-only: no force below `rest`, none pushing.
* The floor is the plane z = 0; friction 0 is a frictionless contact (condim 1).
* Rod-rod contact is on unless asked off (the solver has none: the zero-gravity statics
  comparison switches it off; the twelve-rod's rods pass through each other in some of the
  solver's shapes, see docs/rolling.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import TenslabError

DEFAULT_TIMESTEP = 0.5e-3  # s; benchmarks/plant.py, docs/solver-accuracy.md
DEFAULT_INTEGRATOR = "implicitfast"
INTEGRATORS = ("Euler", "implicit", "implicitfast", "RK4")
TENDON_DAMPING = 5.0  # N s/m along each tendon: the cords' internal loss (the outside model's working value, docs/rolling.md)


@dataclasses.dataclass(frozen=True)
class PlantOptions:
    """What the plant models. SI units."""

    gravity: bool = True
    floor: bool = True
    friction: float = 0.8  # floor sliding friction coefficient (0: frictionless)
    rod_contact: bool = True
    drag: float = 0.0  # N s/m (and N m s/rad) on every rod's free joint: air drag; statics use more
    tendon_damping: float = TENDON_DAMPING
    payload_kg: float = 0.0  # a point mass at the centre, hung from every node (0: none)
    timestep: float = DEFAULT_TIMESTEP
    integrator: str = DEFAULT_INTEGRATOR

    def __post_init__(self):
        if not np.isfinite(self.friction) or self.friction < 0:
            raise TenslabError(f"friction must be >= 0, got {self.friction!r}")
        if not np.isfinite(self.timestep) or self.timestep <= 0:
            raise TenslabError(f"time step must be > 0 s, got {self.timestep!r}")
        if self.integrator not in INTEGRATORS:
            raise TenslabError(f"integrator {self.integrator!r} is not one of {', '.join(INTEGRATORS)}")
        if not np.isfinite(self.payload_kg) or self.payload_kg < 0:
            raise TenslabError(f"payload must be >= 0 kg, got {self.payload_kg!r}")


# Contacts: stiff enough that a node stands within a micrometre of the floor under the
# robot's weight (MuJoCo's default soft contact sinks ~0.2 mm), time constant >= 2 steps.
SOLIMP = "0.99 0.999 0.0001"


def mjcf(robot, options: PlantOptions, rest: np.ndarray) -> str:
    """The MJCF text of the plant; rods along their body z axis, centred at the body origin."""
    o = options
    half = robot.rod_length / 2.0
    r = robot.rod_radius
    solref = f"{4 * o.timestep:g} 1"
    # rods have contype 2 and meet the floor (conaffinity 2); with rod contact, each other too
    rod_aff = 2 if o.rod_contact else 0
    condim = 3 if o.friction > 0 else 1
    lines = [f'<mujoco model="{robot.name}">',
             f'  <option timestep="{o.timestep:g}" integrator="{o.integrator}" '
             f'gravity="0 0 {-9.81 if o.gravity else 0.0}"/>',
             '  <worldbody>']
    if o.floor:
        lines.append(f'    <geom name="floor" type="plane" size="0 0 1" contype="1" conaffinity="2" '
                     f'condim="{condim}" friction="{o.friction:g} 0.005 0.0001" solref="{solref}" solimp="{SOLIMP}"/>')
    for n, (a, b) in enumerate(robot.rods):
        lines += [f'    <body name="rod{n}">',
                  f'      <joint name="rod{n}" type="free" damping="{o.drag:g}"/>',
                  f'      <geom type="capsule" fromto="0 0 {-half:.9g} 0 0 {half:.9g}" size="{r:g}" '
                  f'mass="{robot.rod_mass:.9g}" contype="2" conaffinity="{rod_aff}" '
                  f'condim="1" friction="0 0 0" solref="{solref}" solimp="{SOLIMP}"/>',
                  f'      <site name="n{a}" pos="0 0 {-half:.9g}"/>',
                  f'      <site name="n{b}" pos="0 0 {half:.9g}"/>',
                  '    </body>']
    if o.payload_kg > 0:
        lines += ['    <body name="payload">', '      <freejoint name="payload"/>',
                  f'      <geom type="sphere" size="{r:g}" mass="{o.payload_kg:.9g}" contype="0" conaffinity="0"/>',
                  '      <site name="payload"/>', '    </body>']
    lines += ['  </worldbody>', '  <tendon>']
    for e, (a, b) in enumerate(robot.edges):
        lines += [f'    <spatial name="e{e}" stiffness="{robot.k_eff[e]:.12g}" damping="{o.tendon_damping:g}" '
                  f'springlength="0 {rest[e]:.12g}">',
                  f'      <site site="n{a}"/>', f'      <site site="n{b}"/>', '    </spatial>']
    if o.payload_kg > 0:
        for node in range(robot.n_nodes):  # hangers: slack length set where the plant is placed
            lines += [f'    <spatial name="hang{node}" stiffness="{float(robot.k_eff.max()):.12g}" '
                      f'damping="{o.tendon_damping:g}" springlength="0 {robot.rod_length:.9g}">',
                      f'      <site site="n{node}"/>', '      <site site="payload"/>', '    </spatial>']
    lines += ['  </tendon>', '</mujoco>']
    return "\n".join(lines)
