"""Speed against accuracy: every solver, tolerances 1e-1 .. 1e-9 N, single and batched.

    python benchmarks/speed_accuracy.py [--batch 500] [--repeats 5] [--csv out.csv] [--plot out.png]

For both robots, on random actuation vectors (and, for the twelve-rod, the same vectors made
mirror-symmetric for the half-model), it prints: time per solve (median of --repeats), the
median iterations, and the largest error of the edge lengths and of the heuristic (minimum
over the main step's base type and its sides, docs/paper.md) against a tight reference (DR at
1e-11 N, itself checked against the independent energy-minimisation solver).

Solvers: the compiled kinetic-damping DR (single solve and a batch), its mirror half-model
(twelve-rod), the plain numpy DR of docs/paper.md's scheme (tenslab.relax.literal, projected
rods), and the reference solver (scipy energy minimisation). Machine: prints the core count;
compare ratios within one run.
"""

from __future__ import annotations

import argparse
import csv
import os
import time

import numpy as np
from timing import median_time

from tenslab.policies.heuristic import candidates, evaluate
from tenslab.relax import relax
from tenslab.relax.literal import relax_literal
from tenslab.relax.reference import relax_reference
from tenslab.relax.scene import Scene
from tenslab.robots import load_robot

TOLERANCES = [10.0 ** -p for p in range(1, 10)]
MAIN_STEP = {"six-rod": "CO", "twelve-rod": "PD"}
HALF = Scene(mirror_half=True)


def heuristic(robot, positions, converged):
    return evaluate(positions, candidates(robot, MAIN_STEP[robot.name]), converged).value


class Bench:
    def __init__(self, name, batch, repeats, rng):
        self.robot = robot = load_robot(name)
        d = rng.uniform(robot.d_min, robot.d_max, (batch, robot.n_edges))
        if robot.mirror is not None and not np.any(robot.mirror == np.arange(robot.n_nodes)):
            d = robot.mirror_symmetric(d)  # symmetric: the half-model can run too
        self.d, self.repeats, self.rows = d, repeats, []
        tight = relax(robot, d, tol=1e-11, max_iter=200_000)
        assert tight.converged.all()
        self.lengths, self.h = tight.lengths, heuristic(robot, tight.positions, tight.converged)
        ref = [relax_reference(robot, d[i]) for i in range(3)]
        self.reference_gap = max(np.max(np.abs(r.lengths - self.lengths[i])) for i, r in enumerate(ref))

    def add(self, solver, tol, mode, seconds, iterations, lengths, positions, converged, samples):
        rows = slice(0, len(lengths))
        edge = float(np.max(np.abs(lengths - self.lengths[rows])))
        h = float(np.max(np.abs(heuristic(self.robot, positions, converged) - self.h[rows])))
        self.rows.append(dict(robot=self.robot.name, solver=solver, tol_N=tol, mode=mode, samples=samples,
                              us_per_solve=seconds * 1e6, iterations=float(np.median(iterations)),
                              edge_error_m=edge, heuristic_error_m=h, converged=float(np.mean(converged))))

    def dr(self, tol, scene=None, solver="DR kernel"):
        robot, d = self.robot, self.d
        kw = dict(tol=tol, scene=scene) if scene else dict(tol=tol)
        one = median_time(lambda: relax(robot, d[0], **kw), self.repeats * 10)
        b1 = relax(robot, d[:1], **kw)
        self.add(solver, tol, "single", one, b1.iterations, b1.lengths, b1.positions, b1.converged, 1)
        many = median_time(lambda: relax(robot, d, **kw), self.repeats)
        b = relax(robot, d, **kw)
        self.add(solver, tol, f"batch {len(d)}", many / len(d), b.iterations, b.lengths, b.positions,
                 b.converged, len(d))

    def literal(self, tol):
        out = relax_literal(self.robot, self.d[0], tol=tol, project_rods=True)
        seconds = median_time(lambda: relax_literal(self.robot, self.d[0], tol=tol, project_rods=True), 1)
        self.add("numpy DR (plain)", tol, "single", seconds, [out.iterations], out.lengths[None],
                 out.positions[None], np.array([out.converged]), 1)

    def reference(self):
        n = 3
        t0 = time.perf_counter()
        out = [relax_reference(self.robot, self.d[i]) for i in range(n)]
        seconds = (time.perf_counter() - t0) / n
        self.add("reference (scipy)", float("nan"), "single", seconds, [0] * n,
                 np.array([o.lengths for o in out]), np.array([o.positions for o in out]),
                 np.array([o.converged for o in out]), n)


def print_rows(rows):
    print(f"{'robot':<11} {'solver':<18} {'tol N':>7} {'mode':>10} {'us/solve':>10} {'iter':>6} "
          f"{'edge err m':>11} {'heur err m':>11}")
    for r in rows:
        print(f"{r['robot']:<11} {r['solver']:<18} {r['tol_N']:7.0e} {r['mode']:>10} {r['us_per_solve']:10.1f} "
              f"{r['iterations']:6.0f} {r['edge_error_m']:11.1e} {r['heuristic_error_m']:11.1e}")


def markdown(rows) -> str:
    """The table as Markdown, for docs/solver-accuracy.md."""
    out = ["| robot | solver | tol N | mode | us / solve | iterations | edge error m | heuristic error m |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['robot']} | {r['solver']} | {r['tol_N']:.0e} | {r['mode']} | {r['us_per_solve']:.1f} | "
                   f"{r['iterations']:.0f} | {r['edge_error_m']:.1e} | {r['heuristic_error_m']:.1e} |")
    return "\n".join(out).replace("| nan |", "| - |")


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    colours = {}
    for r in rows:  # one colour per solver and mode, the same in both panels
        colours.setdefault(f"{r['solver']}, {r['mode']}", f"C{len(colours)}")
    for ax, robot in zip(axes, ("six-rod", "twelve-rod")):
        groups = {}
        for r in rows:
            if r["robot"] == robot:
                groups.setdefault(f"{r['solver']}, {r['mode']}", []).append(r)
        for label, rs in groups.items():
            ax.loglog([max(r["edge_error_m"], 1e-16) for r in rs], [r["us_per_solve"] for r in rs],
                      "o-" if len(rs) > 1 else "s", color=colours[label], label=label)
        ax.set_title(robot)
        ax.set_xlabel("largest edge-length error, m")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("time per solve, us")
    handles = {h.get_label(): h for ax in axes for h in ax.get_lines()}
    axes[1].legend(handles.values(), handles.keys(), fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--csv", default=None)
    parser.add_argument("--plot", default=None)
    parser.add_argument("--markdown", default=None, help="Also write the table as Markdown to this file.")
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}, batch: {args.batch}, repeats: {args.repeats} (medians)")
    rng = np.random.default_rng(7)
    rows = []
    for name in ("six-rod", "twelve-rod"):
        bench = Bench(name, args.batch, args.repeats, rng)
        print(f"{name}: tight DR (1e-11 N) vs reference solver on 3 samples: {bench.reference_gap:.1e} m")
        for tol in TOLERANCES:
            bench.dr(tol)
        if name == "twelve-rod":
            for tol in TOLERANCES:
                bench.dr(tol, HALF, "DR half-model")
        for tol in (1e-3, 1e-6):
            bench.literal(tol)
        bench.reference()
        rows += bench.rows
    print_rows(rows)
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    if args.plot:
        plot(rows, args.plot)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(markdown(rows) + "\n")


if __name__ == "__main__":
    main()
