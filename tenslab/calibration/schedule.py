"""The calibration schedule: which actuation vectors the robot is driven through.

Every pose lies inside [d_min + margin, d_max - margin] (the margin keeps actuators off their
end stops and strings off full release), and the robot moves between poses with the
driver's rate-limited ramp, so every intermediate actuation stays inside the same box.
Poses, in order (docs/calibration.md):

1. neutral (the robot's neutral, clipped into the box);
2. each edge alone pulled to d_min + margin, the others neutral: a pose per edge, so every
   edge's rest length is seen both loaded and relieved;
3. `n_random` uniform random vectors in the box (seed `seed`): varied tensions, which is
   what separates relative stiffness from rest length;
4. held out, never fitted: the shipped policies of the robot (clipped into the box) and
   `n_holdout_random` further random vectors from another stream of the same seed.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import TenslabError

DEFAULT_MARGIN = 0.005  # m
HOLDOUT_POLICIES = {"six-rod": ("table2-mgmc-co",), "twelve-rod": ("table4-mgmc-pd", "table4-mgmc-dp")}


@dataclasses.dataclass(frozen=True)
class Schedule:
    d: np.ndarray  # [B, E] commanded actuation, m
    sets: tuple[str, ...]  # [B] "fit" | "holdout"
    labels: tuple[str, ...]  # [B] what each pose is
    margin: float
    seed: int

    def __len__(self) -> int:
        return len(self.d)

    def to_csv_text(self, robot) -> str:
        """One row per pose: pose, set, label, then d per edge in m (`<edge>_m`), exact floats."""
        import pandas as pd
        frame = pd.DataFrame(self.d, columns=[f"{n}_m" for n in robot.edge_names()])
        frame.insert(0, "label", self.labels)
        frame.insert(0, "set", self.sets)
        return frame.to_csv(index_label="pose")


def load_schedule(path, robot, margin: float, seed: int) -> Schedule:
    """A schedule written by `Schedule.to_csv_text`; TenslabError naming the file if it is not one."""
    import pandas as pd
    columns = [f"{n}_m" for n in robot.edge_names()]
    try:
        frame = pd.read_csv(path, keep_default_na=False)
        d = frame[columns].to_numpy(dtype=float)
        sets, labels = tuple(frame["set"].astype(str)), tuple(frame["label"].astype(str))
    except (OSError, ValueError, KeyError) as exc:
        raise TenslabError(f"{path}: not a calibration schedule of robot {robot.name!r}: {exc}") from None
    if not np.isfinite(d).all() or not set(sets) <= {"fit", "holdout"}:
        raise TenslabError(f"{path}: a pose has a non-finite d or a set other than fit/holdout")
    return Schedule(d=d, sets=sets, labels=labels, margin=margin, seed=seed)


def safe_box(robot, margin: float = DEFAULT_MARGIN) -> tuple[np.ndarray, np.ndarray]:
    low, high = robot.d_min + margin, robot.d_max - margin
    if np.any(low >= high):
        raise TenslabError(f"margin {margin * 100:g} cm leaves no actuation range on robot {robot.name!r} "
                           f"(range {robot.d_min.min() * 100:g}..{robot.d_max.max() * 100:g} cm)")
    return low, high


def build_schedule(robot, *, margin: float = DEFAULT_MARGIN, n_random: int | None = None, seed: int = 0,
                   holdout_policies: tuple[str, ...] | None = None, n_holdout_random: int = 8) -> Schedule:
    """The documented schedule (module docstring); n_random defaults to one per edge."""
    low, high = safe_box(robot, margin)
    neutral = np.clip(robot.d_neutral, low, high)
    n_random = robot.n_edges if n_random is None else int(n_random)
    rng_fit, rng_holdout = (np.random.default_rng([seed, stream]) for stream in (1, 2))

    poses, labels = [neutral], ["neutral"]
    for e in range(robot.n_edges):
        pose = neutral.copy()
        pose[e] = low[e]
        poses.append(pose)
        labels.append(f"edge {robot.edge_name(e)}")
    poses.extend(rng_fit.uniform(low, high, (n_random, robot.n_edges)))
    labels.extend(f"random {i}" for i in range(n_random))
    sets = ["fit"] * len(poses)

    names = HOLDOUT_POLICIES.get(robot.name, ()) if holdout_policies is None else holdout_policies
    for name in names:
        from ..policies import load_policy
        poses.append(np.clip(load_policy(name, robot).d, low, high))
        labels.append(f"policy {name}")
    poses.extend(rng_holdout.uniform(low, high, (n_holdout_random, robot.n_edges)))
    labels.extend(f"holdout random {i}" for i in range(n_holdout_random))
    sets += ["holdout"] * (len(poses) - len(sets))
    return Schedule(d=np.array(poses), sets=tuple(sets), labels=tuple(labels), margin=margin, seed=seed)
