"""The paper's check in a dynamics engine: quasi-static landing against the MuJoCo plant's roll.

    python benchmarks/rolling.py [--frictions 0.3 0.8] [--ramps 1 5] [--figure docs/figures/rolling-step.png]

For every shipped policy: the quasi-static landing (tenslab.policies.stepping, what `policy
predict` says), the file's expected landing, and the plant's roll (`policy roll`) at each
friction and ramp time: polygons stood on, where it rests, distance travelled. Prints the
markdown table of docs/rolling.md; --figure draws one rolling step as frames.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from tenslab.physics import PlantOptions
from tenslab.physics.rolling import plant_neutral, roll
from tenslab.policies import load_policy, shipped_policies
from tenslab.policies.replay import replay


def labels(robot, poly, numbering):
    return "(" + ",".join(str(robot.label(n, numbering)) for n in poly) + ")" if poly else "-"


def same(a, b) -> bool:
    return a is not None and b is not None and frozenset(a) == frozenset(b)


def rows_for(name, frictions, ramps, rod_contact=True):
    pol = load_policy(name)
    robot, num = pol.robot, pol.numbering
    quasi = replay(pol).landing
    base = pol.base or quasi.polygons[0]
    neutral = plant_neutral(robot, pol.neutral_d, pol.start_positions, rod_contact)
    out = []
    for friction in frictions:
        for ramp in ramps:
            res = roll(pol, base, friction, ramp, options=PlantOptions(rod_contact=rod_contact),
                       neutral_positions=neutral)
            expected = pol.landing if pol.landing else base
            out.append({
                "policy": name + ("" if rod_contact else " (no rod contact)"), "friction": friction, "ramp": ramp,
                "quasi": " -> ".join(labels(robot, p, num) for p in quasi.polygons),
                "expected": labels(robot, pol.landing, num) if pol.landing else "-",
                "rolled": " -> ".join(labels(robot, p, num) for p in res.bases),
                "rolls": res.rolls, "rest_ok": same(res.rest_base, expected) and res.at_rest,
                "quasi_ok": same(quasi.rest, expected), "distance": res.distance_m, "wall": res.wall_seconds,
                "sim": res.sim_seconds, "result": res})
    return out


def elide(sequence: str, keep: int = 6) -> str:
    """A long "a -> b -> ..." (rocking between two faces) as its first 3 and last 2 items."""
    items = sequence.split(" -> ")
    if len(items) <= keep:
        return sequence
    return " -> ".join(items[:3] + [f"... ({len(items) - 5} more) ..."] + items[-2:])


def table(rows) -> str:
    lines = ["| policy | quasi-static | expected | friction | ramp s | plant: bases stood on | rolls | lands as expected | distance cm |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['policy']} | {r['quasi']}{'' if r['quasi_ok'] else ' ✗'} | {r['expected']} | {r['friction']:g} | "
                     f"{r['ramp']:g} | {elide(r['rolled'])} | {r['rolls']} | {'yes' if r['rest_ok'] else 'no'} | "
                     f"{r['distance'] * 100:.1f} |")
    return "\n".join(lines)


def figure(res, robot, path, title):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    picks = np.linspace(0, len(res.frames) - 1, 6).astype(int)
    fig = plt.figure(figsize=(15, 3.4))
    lo, hi = res.frames.reshape(-1, 3).min(0), res.frames.reshape(-1, 3).max(0)
    for k, i in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), k + 1, projection="3d")
        x = res.frames[i]
        for a, b in robot.edges:
            ax.plot(*zip(x[a], x[b]), color="tab:orange", lw=0.6)
        for a, b in robot.rods:
            ax.plot(*zip(x[a], x[b]), color="k", lw=2.5)
        floor = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]], [lo[0], lo[1]]])
        ax.plot(floor[:, 0], floor[:, 1], 0 * floor[:, 0], color="tab:gray", lw=0.8)
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(0, hi[2]), xticks=[], yticks=[], zticks=[])
        ax.set_box_aspect((hi[0] - lo[0], hi[1] - lo[1], hi[2]))
        ax.set_title(f"t = {res.frame_times[i]:.1f} s", fontsize=9)
        ax.view_init(elev=12, azim=-70)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frictions", type=float, nargs="+", default=[0.3, 0.8])
    ap.add_argument("--ramps", type=float, nargs="+", default=[1.0, 5.0])
    ap.add_argument("--policies", nargs="+", default=shipped_policies())
    ap.add_argument("--figure", help="PNG of table2-mgmc-co's roll at friction 0.8, ramp 5 s")
    args = ap.parse_args()
    print(f"cores: {os.cpu_count()}; frictions {args.frictions}; ramps {args.ramps} s; settle 4 s")
    t0 = time.perf_counter()
    rows = []
    for name in args.policies:
        rows += rows_for(name, args.frictions, args.ramps)
        if load_policy(name).robot.name == "twelve-rod" and name.startswith("table") and not name.endswith("-plant"):
            rows += rows_for(name, args.frictions[-1:], args.ramps[-1:], rod_contact=False)
    print(table(rows))
    wall = np.array([r["wall"] for r in rows])
    print(f"\n{len(rows)} rolls in {time.perf_counter() - t0:.0f} s wall; median {np.median(wall):.2f} s a roll "
          f"({np.median([r['sim'] for r in rows]):.1f} s simulated)")
    if args.figure:
        pol = load_policy("table2-mgmc-co")
        res = next(r["result"] for r in rows if r["policy"] == "table2-mgmc-co" and r["friction"] == 0.8
                   and r["ramp"] == 5.0) if "table2-mgmc-co" in args.policies else roll(pol)
        figure(res, pol.robot, args.figure, "table2-mgmc-co on the MuJoCo plant (friction 0.8, 5 s ramp): "
                                            "(2,7,9) -> (2,9,11) -> (2,8,11)")
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
