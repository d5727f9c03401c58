"""How the in-robot fit's forward model holds the robot in each pose (`Stance`).

Free-floating (docs/paper.md's form-finding, eqs 3-14: a robot hung up, or a model without a
floor) or `standing`: on the floor under its weight (gravity on the rods' masses, a
frictionless ground; relax/scene.py), each pose on the polygon the robot's ground contacts
reported for it. A robot on the floor sags under its own weight by more than the deviations
the fit looks for (docs/calibration.md: ~10 mm of edge length on the six-rod): a
free-floating fit of it bends the springs to mimic the sag and returns rest lengths wrong by
up to 12 mm.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..policies.polygons import polygon_stood_on
from ..relax import relax
from ..relax.scene import FORM_FINDING, GRAVITY, Scene, place_on, with_rod_contact
from .fit_errors import InRobotFitError

SCENES = ("free", "standing")  # the fit's forward model: free-floating, or standing on the floor
AUTO_SCENE = "auto"  # standing when the recording has ground contacts, else free
ON_FLOOR_M = 1e-9  # a relaxed node this close to the ground (the solver puts them at z = 0) is held by it


@dataclasses.dataclass(frozen=True)
class Stance:
    """How the forward model holds the robot in each pose: free-floating (`free`) or `standing`
    on the floor under its weight, pose b on polygon `bases[b]` (node indices)."""

    name: str = "free"
    bases: tuple[tuple[int, ...], ...] | None = None
    rod_contact: bool | None = None  # None: as the robot needs it (relax/scene.py needs_rod_contact)

    @property
    def standing(self) -> bool:
        return self.name == "standing"

    def scene(self, robot) -> Scene:
        """The solver's scene: standing or free, with rod contact where the robot needs it (the
        twelve-rod: a real robot's rods cannot pass through each other, relax/scene.py)."""
        return with_rod_contact(Scene(gravity=True, ground=True) if self.standing else FORM_FINDING, robot,
                                self.rod_contact)

    def subset(self, pick: np.ndarray) -> "Stance":
        if self.bases is None:
            return self
        return Stance(self.name, tuple(b for b, keep in zip(self.bases, pick) if keep), self.rod_contact)

    def load(self, robot):
        """The force on every node (its share of the rods' weight), or None."""
        return np.array([0.0, 0.0, -robot.node_mass * GRAVITY]) if self.standing else None

    def contact(self, positions):
        """[B, N] bool: the nodes the floor holds, or None (free-floating)."""
        return np.asarray(positions)[..., 2] <= ON_FLOOR_M if self.standing else None

    def relax(self, robot, d, x0=None, options=None, **springs):
        """Every pose relaxed as it is held; a standing pose starts from its free shape set on its base."""
        if self.standing and x0 is None:
            free = relax(robot, d, options=options, scene=with_rod_contact(FORM_FINDING, robot, self.rod_contact),
                         **springs)
            x0 = np.stack([place_on(x, base) for x, base in zip(free.positions, self.bases)])
        return relax(robot, d, x0, options=options, scene=self.scene(robot), **springs)


def check_scene(scene: str) -> str:
    """`scene` if it is one the fit knows (auto, free, standing), else InRobotFitError."""
    if scene not in (AUTO_SCENE, *SCENES):
        raise InRobotFitError(f"scene {scene!r} is not one of {AUTO_SCENE}, {', '.join(SCENES)}")
    return scene


def choose_stance(rec, scene: str | None) -> Stance:
    """The fit's stance from `scene` (free, standing, or auto/None: standing when the recording
    says which nodes touched the floor in each pose); TenslabError for what cannot be. A
    standing pose whose touching nodes are not three of one polygon (the robot on a side,
    rocking) gets the base None: `fit_recording` leaves it out."""
    scene = check_scene(AUTO_SCENE if scene is None else scene)
    ground = getattr(rec, "ground", None)
    if scene == AUTO_SCENE:
        scene = "standing" if ground is not None else "free"
    if scene == "free":
        return Stance("free")
    if ground is None:
        raise InRobotFitError("scene standing needs the nodes touching the floor in each pose (the recording's "
                              "'ground' column, from the robot's ground contacts, STAT gnd=); this recording has "
                              "none: fit it with scene free")
    polygons = [p for group in rec.robot.polygons.values() for p in group]
    bases = [polygon_stood_on(polygons, touching or ()) for touching in ground]
    return Stance("standing", tuple(None if b is None else tuple(int(n) for n in b) for b in bases))


def standing_poses(rec, stance: Stance):
    """(the recording without the poses that stood on no polygon, the stance of the rest, what was left out)."""
    keep = np.array([b is not None for b in stance.bases]) if stance.standing else np.ones(len(rec.d), bool)
    if keep.all():
        return rec, stance, []
    left_out = [f"pose {b} ({rec.labels[b]}, {rec.sets[b]}): touching the floor with nodes "
                f"{', '.join(str(rec.robot.label(n)) for n in rec.ground[b]) or 'none'}, not three of one polygon "
                "(on a side or rocking): left out of the standing fit" for b in np.flatnonzero(~keep)]
    rest = dataclasses.replace(rec, d=rec.d[keep], lengths=rec.lengths[keep], sets=rec.sets[keep],
                               labels=rec.labels[keep], ground=[g for g, k in zip(rec.ground, keep) if k],
                               tensions=None if rec.tensions is None else rec.tensions[keep])
    return rest, stance.subset(keep), left_out
