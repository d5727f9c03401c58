"""Speed of the in-robot fit: the exact Jacobian (implicit differentiation) against forward
differences in one batched relax call, and whole fits of the default schedule; then the same
for the standing scene (the robot on the floor under its weight, as on the MuJoCo plant):
the implicit Jacobian with the floor's contacts against central differences of the standing
solve (accuracy and cost), and a whole standing fit.

    python benchmarks/calibration_fit.py [--runs 3]

Prints the median of several runs, the batch sizes and the core count. Numbers depend on the
machine and its load: compare the ratios measured in one run.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
from timing import median_time

from tenslab.calibration.fit import Stance, fit_recording
from tenslab.calibration.record import record
from tenslab.calibration.schedule import build_schedule
from tenslab.calibration.sensitivity import sensitivities
from tenslab.calibration.synthetic import SolverMeasurer, hidden_parameters
from tenslab.relax import relax
from tenslab.robots import load_robot


def forward_differences(robot, d, base, k, l0, step=1e-5, scene=Stance().scene):
    """What the fit did before sensitivity.py: one relax of (rest and ln k perturbations) x poses."""
    n_pose, n_edge = d.shape
    rest = np.tile(l0, (2 * n_edge, n_pose, 1))
    logk = np.zeros((2 * n_edge, n_pose, n_edge))
    for e in range(n_edge):
        rest[e, :, e] += step
        logk[n_edge + e, :, e] += step
    batch = relax(robot, np.tile(d, (2 * n_edge, 1)), np.tile(base.positions, (2 * n_edge, 1, 1)), tol=1e-9,
                  k_eff=k * np.exp(logk.reshape(-1, n_edge)), l0_sum=rest.reshape(-1, n_edge), scene=scene)
    return (batch.lengths.reshape(2 * n_edge, n_pose, n_edge) - base.lengths) / step


def central_differences(robot, d, base, k, l0, scene, step=1e-6):
    """[parameter, pose, edge]: both signs of every rest and ln k perturbation, one relax call."""
    plus = forward_differences(robot, d, base, k, l0, step, scene)
    minus = forward_differences(robot, d, base, k, l0, -step, scene)
    return 0.5 * (plus + minus)


def standing(robot, runs):
    """The standing scene: implicit Jacobian with contacts against central differences, and a fit."""
    sched = build_schedule(robot)
    d = sched.d[np.array(sched.sets) == "fit"]
    k, l0 = robot.k_eff, robot.l0_sum
    polygon = robot.polygons[next(iter(robot.polygons))][0]
    stance = Stance("standing", (polygon,) * len(d))
    base = stance.relax(robot, d, k_eff=k, l0_sum=l0, options=None)

    def exact():
        return sensitivities(robot, base.positions, k, d + l0, stance.load(robot), stance.contact(base.positions))

    central = median_time(lambda: central_differences(robot, d, base, k, l0, stance.scene), max(1, runs // 2))
    implicit = median_time(exact, runs)
    fd = central_differences(robot, d, base, k, l0, stance.scene).transpose(1, 2, 0)
    analytic = np.concatenate(exact()[:2], -1)
    free = np.concatenate(sensitivities(robot, base.positions, k, d + l0)[:2], -1)
    scale = np.abs(fd).max()
    print(f"{robot.name} standing: Jacobian of {len(d)} poses x {2 * robot.n_edges} parameters: central differences "
          f"{central * 1e3:.0f} ms ({4 * robot.n_edges * len(d)} standing relaxations), implicit with contacts "
          f"{implicit * 1e3:.0f} ms ({central / implicit:.0f}x); largest difference between them "
          f"{np.abs(fd - analytic).max() / scale:.1e} of the largest entry (free-floating implicit on the same "
          f"shapes: {np.abs(fd - free).max() / scale:.1e})")
    truth = hidden_parameters(robot, 1)
    rec = record(robot, sched, SolverMeasurer(robot, truth, seed=0, base=polygon), repeats=8)
    seconds = median_time(lambda: fit_recording(rec), max(1, runs // 2))
    print(f"{robot.name} standing: whole fit of {len(d)} fit poses + {len(sched) - len(d)} held out: {seconds:.2f} s")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--standing-only", action="store_true", help="Only the standing scene's part.")
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}, median of {args.runs} runs")
    for name in () if args.standing_only else ("six-rod", "twelve-rod"):
        robot = load_robot(name)
        sched = build_schedule(robot)
        d = sched.d[np.array(sched.sets) == "fit"]
        k, l0 = robot.k_eff, robot.l0_sum
        base = relax(robot, d, tol=1e-9, k_eff=k, l0_sum=l0)
        fd = median_time(lambda: forward_differences(robot, d, base, k, l0), args.runs)
        exact = median_time(lambda: sensitivities(robot, base.positions, k, d + l0), args.runs)
        print(f"{name}: Jacobian of {len(d)} poses x {2 * robot.n_edges} parameters: forward differences "
              f"{fd * 1e3:.0f} ms ({2 * robot.n_edges * len(d)} relaxations), exact {exact * 1e3:.0f} ms "
              f"({fd / exact:.1f}x)")
        truth = hidden_parameters(robot, 1)
        rec = record(robot, sched, SolverMeasurer(robot, truth, seed=0, tensions=robot.edge_kind == "spool"),
                     repeats=8)
        seconds = median_time(lambda: fit_recording(rec), args.runs)
        print(f"{name}: whole fit of {len(d)} fit poses + {len(sched) - len(d)} held out: {seconds:.2f} s")
    standing(load_robot("six-rod"), args.runs)


if __name__ == "__main__":
    main()
