"""What each scene term costs and what it changes (issue 7): lengths, heuristic, tipping point.

    python benchmarks/scenes.py [--repeats 5]

Terms: free-floating form-finding (the paper), ground contact alone, gravity with ground
contact (the robot standing under its own weight on its base), and the mirror half-model
of the twelve-rod. For gravity it scales a policy's actuation from the neutral,
d = neutral + a (d_policy - neutral), and finds the fraction a* at which the heuristic
(on the policy's base and axis) crosses zero, free-floating and standing: does the weight
move the predicted start of the step?
"""

from __future__ import annotations

import argparse
import os

import numpy as np
from scipy.optimize import brentq
from timing import median_time

from tenslab.policies import load_policy
from tenslab.policies.heuristic import candidates, evaluate
from tenslab.policies.replay import replay
from tenslab.relax import relax
from tenslab.relax.scene import Scene, place_on

STANDING = Scene(gravity=True, ground=True)


def standing(policy, d, base, x0=None):
    """The shape for d standing on `base` under its own weight (starting from the free shape)."""
    robot = policy.robot
    free = relax(robot, d, policy.start_positions if x0 is None else x0)
    return relax(robot, d, place_on(free.positions[0], base), scene=STANDING, max_iter=100_000), free


def heuristic(policy, positions, base, axis, converged=True):
    cand = candidates(policy.robot, policy.step, base, axis)
    return float(evaluate(positions[None], cand, np.array([converged])).value[0])


def tipping_fraction(policy, base, axis, weight: bool) -> float:
    """Fraction a of the policy's actuation at which the heuristic on (base, axis) reaches 0."""
    def h(a):
        d = policy.neutral_d + a * (policy.d - policy.neutral_d)
        if weight:
            stand, _ = standing(policy, d, base)
            r = stand[0]
        else:
            r = relax(policy.robot, d, policy.start_positions)[0]
        return heuristic(policy, r.positions, base, axis, r.converged)
    return brentq(h, 0.0, 1.0, xtol=1e-4)


def gravity_effect(name, repeats):
    policy = load_policy(name)
    rep = replay(policy)
    base, axis = rep.heuristic.base(0), rep.heuristic.axis(0)
    robot = policy.robot
    neutral = relax(robot, policy.neutral_d, policy.start_positions)[0]
    x0 = place_on(neutral.positions, base)
    half_way = policy.neutral_d + 0.5 * (policy.d - policy.neutral_d)  # still standing: a fair solve to time
    t_free = median_time(lambda: relax(robot, half_way, x0), repeats)
    t_ground = median_time(lambda: relax(robot, half_way, x0, scene=Scene(ground=True)), repeats)
    t_stand = median_time(lambda: relax(robot, half_way, x0, scene=STANDING), repeats)
    stand = relax(robot, policy.neutral_d, x0, scene=STANDING)[0]
    sag = np.abs(stand.lengths - neutral.lengths)
    h_free = heuristic(policy, neutral.positions, base, axis)
    h_stand = heuristic(policy, stand.positions, base, axis, stand.converged)
    a_free = tipping_fraction(policy, base, axis, weight=False)
    a_stand = tipping_fraction(policy, base, axis, weight=True)
    print(f"{name} on base {[robot.label(n) for n in base]}, axis {[robot.label(n) for n in axis]}:")
    print(f"  time per solve, half the policy's actuation from the standing neutral: free {t_free * 1e6:.0f} us, "
          f"ground only {t_ground * 1e6:.0f} us, gravity + ground {t_stand * 1e6:.0f} us")
    print(f"  neutral standing under {robot.total_mass} kg: edge lengths change by up to {sag.max() * 1000:.1f} mm "
          f"(rms {np.sqrt(np.mean(sag ** 2)) * 1000:.1f} mm); heuristic {h_free * 100:+.2f} cm free, "
          f"{h_stand * 100:+.2f} cm standing")
    print(f"  the heuristic reaches 0 at {a_free:.3f} of the policy's actuation free-floating, "
          f"{a_stand:.3f} standing under its weight (frictionless ground; past it the standing solve rolls "
          f"onto the next polygon)")


def half_model_cost(repeats, batch):
    policy = load_policy("table4-mgmc-pd")
    robot = policy.robot
    rng = np.random.default_rng(3)
    d = robot.mirror_symmetric(rng.uniform(robot.d_min, robot.d_max, (batch, robot.n_edges)))
    full = median_time(lambda: relax(robot, d), repeats) / batch
    half = median_time(lambda: relax(robot, d, scene=Scene(mirror_half=True)), repeats) / batch
    gap = np.max(np.abs(relax(robot, d).lengths - relax(robot, d, scene=Scene(mirror_half=True)).lengths))
    print(f"twelve-rod mirror half-model, batch {batch}: {full * 1e6:.1f} us/sample full, {half * 1e6:.1f} us/sample "
          f"half ({full / half:.2f}x); largest edge-length difference {gap:.1e} m")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}, repeats: {args.repeats} (medians)")
    for name in ("table2-mgmc-co", "table1-oc", "table4-mgmc-pd"):
        gravity_effect(name, args.repeats * 10)
    half_model_cost(args.repeats, 500)


if __name__ == "__main__":
    main()
