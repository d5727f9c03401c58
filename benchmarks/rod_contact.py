"""Rods that touch (issue 21 item 3): the solver's rod contact term measured.

    python benchmarks/rod_contact.py [--runs 5] [--batch 64]

1. Closest rods (surface to surface) of the twelve-rod's Table 4 PD shape with and without
   rod contact, as `tenslab relax --policy table4-mgmc-pd --json` reports them.
2. Cost: the same batch (Table 4 PD with a 4 mm random spread, `--batch` samples, and one
   sample) relaxed with and without rod contact, median of `--runs` after a warm-up, with the
   core count and load average (the machine's load moves absolute times; compare the ratio).
3. Statics against the MuJoCo plant (its own capsule contact, an independent engine): zero
   gravity (every twelve-rod shipped policy), and standing on the floor under gravity (Table 4
   PD and DP on their bases): the largest edge-length difference with and without the
   solver's rod contact.
4. With `--recording REC.csv` (a twelve-rod session on the plant, e.g. `tenslab calibrate --port
   "sim://twelve-rod?seed=3&physics=mujoco&timescale=20" --robot twelve-rod --random 6
   --holdout-random 3 --repeats 16 --ramp-speed 4 --out cal.toml`, which writes cal.data.csv):
   its nominal rms error with and without rod contact in the fit's forward model, and the
   standing fit with rod contact (held out: nominal -> calibrated). Slow: ~20 min on 2 loaded cores.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
from timing import median_time

from tenslab.physics.statics import rest_shape, statics_options
from tenslab.policies import load_policy
from tenslab.relax import relax
from tenslab.relax.scene import Scene, closest_rod_gap, place_on

TWELVE = ("table4-mgmc-pd", "table4-mgmc-dp", "table1-pd", "table1-dp", "neutral-twelve-rod-12cm",
          "neutral-twelve-rod-16cm")


def gaps():
    pol = load_policy("table4-mgmc-pd")
    for on in (False, True):
        x = relax(pol.robot, pol.d, pol.start_positions, scene=Scene(rod_contact=on)).positions[0]
        gap, pair = closest_rod_gap(pol.robot, x)
        print(f"table4-mgmc-pd, rod contact {'on ' if on else 'off'}: closest rods {pair}, {gap * 1e3:+.3f} mm "
              "surface to surface")


def cost(runs: int, n_batch: int):
    pol = load_policy("table4-mgmc-pd")
    robot = pol.robot
    rng = np.random.default_rng(3)
    d = np.clip(pol.d + rng.normal(0.0, 0.004, (n_batch, robot.n_edges)), robot.d_min, robot.d_max)
    print(f"cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}")
    for size in (1, n_batch):
        out = {}
        for on in (False, True):
            scene = Scene(rod_contact=on)
            batch = relax(robot, d[:size], pol.start_positions, scene=scene)
            out[on] = median_time(lambda: relax(robot, d[:size], pol.start_positions, scene=scene), runs)
            print(f"  batch {size:3d}, rod contact {'on ' if on else 'off'}: {out[on] * 1e3:8.1f} ms "
                  f"(median of {runs}), iterations median {np.median(batch.iterations):.0f}, "
                  f"converged {batch.converged.sum()}/{size}")
        print(f"  batch {size}: rod contact costs {out[True] / out[False]:.1f}x")


def _align(x, ref):
    a, b = x[:, :2] - x[:, :2].mean(0), ref[:, :2] - ref[:, :2].mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    out = x.copy()
    out[:, :2] = a @ (u @ vt) + ref[:, :2].mean(0)
    return out


def statics():
    print("zero gravity, no floor: largest |solver - plant| edge length (plant with rod contact)")
    for name in TWELVE:
        pol = load_policy(name)
        robot = pol.robot
        x0 = robot.initial_positions  # rods apart (the plant refuses a start whose rods overlap)
        on = relax(robot, pol.d, x0, scene=Scene(rod_contact=True), tol=1e-8, max_iter=2_000_000)
        off = relax(robot, pol.d, x0, tol=1e-8, max_iter=2_000_000)
        plant = rest_shape(robot, pol.d, x0, statics_options(robot, rod_contact=True), tol=1e-6)
        print(f"  {name:24s} with {np.abs(on.lengths - plant.lengths).max() * 1e3:7.3f} mm, without "
              f"{np.abs(off.lengths - plant.lengths).max() * 1e3:7.3f} mm (plant converged {bool(plant.converged[0])})")
    print("standing under gravity on a frictionless floor: largest |solver - plant| edge length and node position")
    for name in ("table4-mgmc-pd", "table4-mgmc-dp", "neutral-twelve-rod-12cm"):
        pol = load_policy(name)
        robot = pol.robot
        lift = np.array([0.0, 0.0, robot.rod_radius])
        row = []
        free = relax(robot, pol.d, robot.initial_positions, scene=Scene(rod_contact=True), tol=1e-9,
                     max_iter=2_000_000)
        base = pol.base if pol.base is not None else next(iter(robot.polygons.values()))[0]  # neutral: first polygon
        start = place_on(free.positions[0], base)
        plant = rest_shape(robot, pol.d, start + lift, statics_options(robot, gravity=True, floor=True,
                                                                        rod_contact=True), tol=1e-6)[0]
        for on in (True, False):
            scene = Scene(gravity=True, ground=True, rod_contact=on)
            standing = relax(robot, pol.d, start, scene=scene, tol=1e-9, max_iter=2_000_000)[0]
            node = np.abs(_align(plant.positions - lift, standing.positions) - standing.positions).max()
            row.append(f"{'with' if on else 'without'} {np.abs(standing.lengths - plant.lengths).max() * 1e3:7.3f} mm "
                       f"(nodes {node * 1e3:.3f} mm, converged {standing.converged})")
        print(f"  {name:24s} " + ", ".join(row) + f" (plant converged {plant.converged})")


def calibration(path):
    import dataclasses
    import time

    from tenslab.calibration.fit import choose_stance, fit_recording, nominal_prior, rms_error, standing_poses
    from tenslab.calibration.record import load_recording
    from tenslab.robots import load_robot

    robot = load_robot("twelve-rod")
    rec = load_recording(path, robot)
    kept, stance, left_out = standing_poses(rec, choose_stance(rec, None))
    nominal = nominal_prior(robot)
    for on in (False, True):
        held = dataclasses.replace(stance, rod_contact=on)
        row = []
        for which in ("fit", "holdout"):
            pick = kept.select(which)
            rms = rms_error(robot, kept.d[pick], kept.mean_lengths[pick], nominal.k_eff, nominal.l0_sum,
                            stance=held.subset(pick))
            row.append(f"{which} {rms * 1e3:.2f} mm ({pick.sum()} poses)")
        print(f"nominal springs, rod contact {'on ' if on else 'off'}: " + ", ".join(row))
    t0 = time.perf_counter()
    fit = fit_recording(rec, rod_contact=True)
    held = fit.rms["holdout"]
    print(f"standing fit with rod contact ({time.perf_counter() - t0:.0f} s, {fit.nfev} evaluations, "
          f"{len(left_out)} poses left out): chi2/dof {fit.ident.chi2_per_dof:.2f}, held out "
          f"{held['nominal'] * 1e3:.2f} -> {held['calibrated'] * 1e3:.2f} mm "
          f"({held['nominal'] / held['calibrated']:.1f}x)")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--only", choices=("gaps", "cost", "statics"))
    parser.add_argument("--recording", help="a twelve-rod recording on the plant: re-fit it (item 4 above)")
    args = parser.parse_args()
    if args.recording:
        calibration(args.recording)
        return
    if args.only in (None, "gaps"):
        gaps()
    if args.only in (None, "statics"):
        statics()
    if args.only in (None, "cost"):
        cost(args.runs, args.batch)


if __name__ == "__main__":
    main()
