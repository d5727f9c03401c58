"""Speed against accuracy for the MuJoCo plant: time step and integrator.

    python benchmarks/plant.py [--steps-ms 0.25 0.5 1 2] [--integrators Euler implicitfast RK4]

For every time step and integrator:
* statics error: the largest |plant - DR| edge length of the damped zero-gravity rest shape
  (no floor, no rod contact) for Table 2 (six-rod) and Table 4 MGMC PD (twelve-rod), with
  the DR at tol 1e-9 N as the reference;
* landing outcome: table2-mgmc-co rolled at friction 0.8, 5 s ramp, 4 s settle (bases stood on);
* cost: wall seconds per simulated second of the standing, rolling robot (both robots).
Then the cost of one roll against one quasi-static landing prediction (`policy predict`).
Ratios are from one run of this script; absolute times depend on the machine's load.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
from timing import median_time

from tenslab.errors import TenslabError
from tenslab.physics import PlantOptions
from tenslab.physics.rolling import plant_neutral, roll
from tenslab.physics.statics import rest_shape, statics_options
from tenslab.policies import load_policy
from tenslab.policies.replay import replay
from tenslab.relax import relax


def statics_error(pol, options) -> float:
    robot = pol.robot
    dr = relax(robot, pol.d, pol.start_positions, tol=1e-9, max_iter=500_000)[0]
    try:
        plant = rest_shape(robot, pol.d, pol.start_positions, options, tol=1e-7)[0]
    except TenslabError:  # unstable (RK4 with the statics' drag): a result of this table
        return float("nan")
    return float(np.abs(plant.lengths - dr.lengths).max()) if plant.converged else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps-ms", type=float, nargs="+", default=[0.25, 0.5, 1.0, 2.0])
    ap.add_argument("--integrators", nargs="+", default=["Euler", "implicitfast", "RK4"])
    args = ap.parse_args()
    six, twelve = load_policy("table2-mgmc-co"), load_policy("table4-mgmc-pd")
    neutral = {p.name: plant_neutral(p.robot, p.neutral_d, p.start_positions) for p in (six, twelve)}
    print(f"cores: {os.cpu_count()}; DR reference tol 1e-9 N; roll: friction 0.8, ramp 5 s, settle 4 s")
    print("| integrator | dt ms | statics err six-rod m | statics err twelve-rod m | table2 roll: bases | "
          "six-rod wall s / sim s | twelve-rod wall s / sim s |")
    print("|---|---|---|---|---|---|---|")
    for integrator in args.integrators:
        for dt_ms in args.steps_ms:
            dt = dt_ms / 1000.0
            errs = [statics_error(p, statics_options(p.robot, timestep=dt, integrator=integrator)) for p in (six, twelve)]
            cost, seq = [], "-"
            for p in (six, twelve):
                try:
                    res = roll(p, options=PlantOptions(timestep=dt, integrator=integrator),
                               neutral_positions=neutral[p.name])
                except TenslabError as exc:  # a blow-up is a result of this table
                    cost.append(float("nan"))
                    seq = f"fails: {str(exc)[:40]}" if p is six else seq
                    continue
                cost.append(res.wall_seconds / res.sim_seconds)
                if p is six:
                    seq = " -> ".join("(" + ",".join(str(six.robot.label(n)) for n in b) + ")" for b in res.bases)
            print(f"| {integrator} | {dt_ms:g} | {errs[0]:.1e} | {errs[1]:.1e} | {seq} | {cost[0]:.3f} | {cost[1]:.3f} |",
                  flush=True)
    t_quasi = median_time(lambda: replay(six), repeats=5)
    t_roll = median_time(lambda: roll(six, neutral_positions=neutral[six.name]), repeats=3)
    print(f"\none quasi-static landing prediction (replay: relax + tipping) {t_quasi * 1000:.1f} ms; one roll at the "
          f"defaults (9.5 s simulated) {t_roll:.2f} s: a roll costs {t_roll / t_quasi:.0f}x the quasi-static prediction")


if __name__ == "__main__":
    main()
