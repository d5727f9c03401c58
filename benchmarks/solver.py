"""Time per solve and edge-length error of the DR solver, both robots, single and batched.

    python benchmarks/solver.py [--batch 500] [--repeats 5]

Beside tenslab's compiled kernel it runs, in the same process, a straightforward numpy DR
(`tenslab.relax.literal` with rod projection: docs/paper.md's scheme written plainly) so the
ratio is measured on the same machine at the same moment. Errors are against the
independent reference solver (energy minimisation) on a few samples, and against a tight
(1e-11 N) DR on the whole batch. Prints medians of several runs, the batch size and the
core count. Also times a whole `tenslab relax` CLI call (numba cache warm).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np
from timing import median_time

from tenslab.relax import relax
from tenslab.relax.literal import relax_literal
from tenslab.relax.reference import relax_reference
from tenslab.robots import load_robot

TOLERANCES = (1e-3, 1e-6, 1e-9)


def bench_robot(name, batch, repeats, rng):
    robot = load_robot(name)
    d = rng.uniform(robot.d_min, robot.d_max, (batch, robot.n_edges))
    tight = relax(robot, d, tol=1e-11, max_iter=100_000).lengths
    n_ref = 3
    ref = np.array([relax_reference(robot, d[i]).lengths for i in range(n_ref)])
    ref_gap = np.max(np.abs(tight[:n_ref] - ref))
    print(f"\n{name}: {robot.n_nodes} nodes, {robot.n_edges} edges; tight DR vs reference solver on "
          f"{n_ref} samples: {ref_gap:.1e} m")
    print(f"{'solver':<22} {'tol N':>7} {'single us':>10} {'batch us/sample':>16} {'median iter':>12} "
          f"{'max edge err m':>15}")
    for tol in TOLERANCES:
        single = median_time(lambda: relax(robot, d[0], tol=tol), repeats * 20)
        many = median_time(lambda: relax(robot, d, tol=tol), repeats) / batch
        out = relax(robot, d, tol=tol)
        err = np.max(np.abs(out.lengths - tight))
        print(f"{'tenslab kernel':<22} {tol:7.0e} {single * 1e6:10.1f} {many * 1e6:16.2f} "
              f"{np.median(out.iterations):12.0f} {err:15.1e}")
    for tol in (1e-6,):
        one = median_time(lambda: relax_literal(robot, d[0], tol=tol, project_rods=True), repeats)
        lit = relax_literal(robot, d[0], tol=tol, project_rods=True)
        err = np.max(np.abs(lit.lengths - tight[0]))
        print(f"{'numpy DR (plain)':<22} {tol:7.0e} {one * 1e6:10.1f} {'-':>16} {lit.iterations:12d} {err:15.1e}")
        drift = relax_literal(robot, d[0], tol=tol, project_rods=False)
        err = np.max(np.abs(drift.lengths - tight[0]))
        print(f"{'numpy DR, eq 13 only':<22} {tol:7.0e} {'':>10} {'':>16} {drift.iterations:12d} {err:15.1e}"
              f"   (rod drift {drift.rod_error * 1000:.1f} mm)")


def cli_cold_start(repeats):
    cmd = [sys.executable, "-m", "tenslab.cli", "relax", "--policy", "table2-mgmc-co"]
    subprocess.run(cmd, capture_output=True, check=True)  # fills the numba cache if empty
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=True)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}, batch: {args.batch}, repeats: {args.repeats} (medians)")
    rng = np.random.default_rng(2024)
    for name in ("six-rod", "twelve-rod"):
        bench_robot(name, args.batch, args.repeats, rng)
    print(f"\n`tenslab relax --policy table2-mgmc-co` whole process, numba cache warm: "
          f"{cli_cold_start(args.repeats):.2f} s (median of {args.repeats})")


if __name__ == "__main__":
    main()
