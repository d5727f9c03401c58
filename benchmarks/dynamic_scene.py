"""What the dynamic scene costs to plan: a dry run of forward-roll (ground scene) against
forward-roll-dynamic (each of its 6 deformations also rolled on the MuJoCo plant).

    python benchmarks/dynamic_scene.py [--repeats 3]

Both are dry runs in this process (`tenslab run EXPERIMENT --dry-run`'s session.dry_run: the
predictions only, no robot), after one warm-up of each (numba's kernels and MuJoCo loaded).
Prints the median wall time of each, the ratio, the seconds per simulated roll and the
landings the dynamic scene predicts against the quasi-static ones (docs/experiment-format.md
"[scene]").
"""

from __future__ import annotations

import argparse
import os
import statistics
import time


def dry_run(name: str):
    from tenslab.experiments.loader import load_experiment
    from tenslab.runner.executor import Executor, MemoryJournal
    from tenslab.runner.plan import plan
    exp = load_experiment(name)
    journal = MemoryJournal()
    t0 = time.perf_counter()
    Executor(exp, exp.model.predictor, journal).run(plan(exp))
    return time.perf_counter() - t0, journal.records()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}, repeats: {args.repeats} (after one warm-up each)")
    times = {}
    for name in ("forward-roll", "forward-roll-dynamic"):
        dry_run(name)
        runs = [dry_run(name) for _ in range(args.repeats)]
        times[name] = statistics.median(t for t, _ in runs)
        records = runs[-1][1]
        print(f"{name:<22} median {times[name]:7.2f} s")
    rolls = [r for r in records if r["kind"] == "prediction" and r.get("dynamic")]
    print(f"ratio dynamic / ground: {times['forward-roll-dynamic'] / times['forward-roll']:.1f}x; "
          f"{len(rolls)} rolls, {(times['forward-roll-dynamic'] - times['forward-roll']) / len(rolls):.2f} s each")
    for r in rolls:
        d = r["dynamic"]
        print(f"  {r['unit']} part {r['part']} {r['policy']:<28} quasi-static {r['landing']['polygons']} | "
              f"plant {d['bases']} rest {d['rest_base'] if d['at_rest'] else 'not at rest'}, "
              f"{d['distance_m'] * 100:.1f} cm, {d['max_tension_N']:.1f} N")


if __name__ == "__main__":
    main()
