"""Benchmark of the policy searches (issue 3 targets on this machine, process start excluded):

* greedy, six-rod CO from base (0, 8, 9) (fig5): <= 0.05 s
* MGMC, six-rod CO with the paper's settings, 30 generations x 500 samples = 15,000
  relaxations: <= 0.5 s

Prints the median of several runs, the part spent in the relaxation kernel call, batch
sizes and the core count. Run: python benchmarks/search.py [--repeats N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numba

from tenslab.policies import space
from tenslab.policies.greedy import greedy
from tenslab.policies.mgmc import mgmc
from tenslab.relax import SolverOptions, solver
from tenslab.robots import load_robot


class Clocks:
    """Adds up wall time inside the kernel call and inside `relax()`: what is left is the search's own."""

    def __init__(self):
        self.kernel = self.relax = 0.0

    def _wrap(self, owner, name, field):
        real = getattr(owner, name)

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            out = real(*args, **kwargs)
            setattr(self, field, getattr(self, field) + time.perf_counter() - t0)
            return out
        setattr(owner, name, timed)
        return owner, name, real

    def __enter__(self):
        self._restore = [self._wrap(solver, "_run_kernel", "kernel"), self._wrap(space, "relax", "relax")]
        return self

    def __exit__(self, *exc):
        for owner, name, real in self._restore:
            setattr(owner, name, real)


def measure(label, fn, repeats):
    fn()  # JIT load / warm caches
    runs, result = [], None
    for _ in range(repeats):
        with Clocks() as clock:
            t0 = time.perf_counter()
            result = fn()
            runs.append((time.perf_counter() - t0, clock.kernel, clock.relax))
    total, kernel, relax = (statistics.median(r[i] for r in runs) for i in range(3))
    print(f"{label}: median {total * 1e3:8.2f} ms over {repeats} runs (min {min(r[0] for r in runs) * 1e3:.2f}); "
          f"kernel {kernel * 1e3:.2f} ms, relax() around it {(relax - kernel) * 1e3:.2f} ms, "
          f"search bookkeeping {(total - relax) * 1e3:.2f} ms; {result.evaluations} relaxations")
    return result, total


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    robot = load_robot("six-rod")
    print(f"cores: {os.cpu_count()}, numba threads: {numba.get_num_threads()}")
    base = [robot.node(v, "fig5") for v in (0, 8, 9)]
    g, g_time = measure("greedy six-rod CO base (0 8 9)", lambda: greedy(robot, "CO", base=base), args.repeats)
    print(f"  batches of <= {robot.n_edges} children, {g.expansions} expansions, heuristic {g.value * 100:+.2f} cm, "
          f"target <= 50 ms: {'met' if g_time <= 0.05 else 'NOT met'}")
    for preset in ("fast", "balanced"):  # `tenslab search mgmc` defaults to fast (docs/solver-accuracy.md)
        options = SolverOptions.preset(preset)
        m, m_time = measure(f"MGMC six-rod CO 30 x 500, accuracy {preset} (tol {options.tol:g} N)",
                            lambda: mgmc(robot, "CO", generations=30, samples=500, delta=0.01, seed=1, options=options),
                            args.repeats)
        print(f"  batches of 500, heuristic {m.value * 100:+.4f} cm, target <= 500 ms: "
              f"{'met' if m_time <= 0.5 else 'NOT met'}")


if __name__ == "__main__":
    main()
