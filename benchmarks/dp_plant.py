"""Table 4 DP on the plant: candidates around the paper's policy, scored with rod contact, rolled.

    python benchmarks/dp_plant.py [--seed 4] [--samples 800] [--delta-cm 5] [--shares 0.62 0.85]
        [--roll 160] [--write tenslab/policies/data/table4-mgmc-dp-plant.toml]

Why not `tenslab search mgmc --verify plant`: every DP candidate its samples and its gentler
answers offer rolls on past (2,4,6,8) (docs/rolling.md "Plant-verified policies"); the ones
that tip least hard sit in a thin band above the plant's tipping threshold (0.636 of the
paper's actuation), which samples drawn within +-delta of the best rarely visit. This draws
each sample as the paper's policy taken a random share (uniform in --shares) of the way from
the 12 cm neutral, every mirror pair then moved uniformly within +-delta and clipped to its
range; scores them in the search's space with rod contact (tenslab.policies.space,
`rod_contact=True`); keeps those that tip (heuristic < 0) and whose quasi-static landing is
(2,4,6,8) after one roll; rolls the --roll gentlest of them (heuristic closest to 0 first) on
the plant at friction 0.8 and a 5 s ramp (screened, as --verify plant screens), and confirms
each one that stops on (2,4,6,8) with a full roll. One JSON line per candidate rolled.
Reproducible from --seed.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import time

import numpy as np

from tenslab.physics.rolling import plant_neutral, roll, roll_batch
from tenslab.policies import load_policy
from tenslab.policies.files import write_policy
from tenslab.policies.space import search_space
from tenslab.policies.stepping import predict_landing

FRICTION, RAMP_S = 0.8, 5.0  # `tenslab policy roll`'s defaults


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--samples", type=int, default=800)
    ap.add_argument("--delta-cm", type=float, default=5.0)
    ap.add_argument("--shares", type=float, nargs=2, default=(0.62, 0.85))
    ap.add_argument("--roll", type=int, default=160, help="roll at most this many eligible candidates")
    ap.add_argument("--write", help="write the first candidate confirmed by a full roll as this policy file")
    args = ap.parse_args()

    paper = load_policy("table4-mgmc-dp")
    robot = paper.robot
    space = search_space(robot, "DP", base=paper.base, axis=paper.axis, neutral=paper.neutral_d, rod_contact=True)
    first = np.array([u[0] for u in space.units])
    u_paper, u_neutral = paper.d[first], space.unit_neutral
    rng = np.random.default_rng(args.seed)
    shares = rng.uniform(args.shares[0], args.shares[1], args.samples)[:, None]
    delta = args.delta_cm / 100.0
    units = u_neutral + shares * (u_paper - u_neutral)
    units = np.clip(units + rng.uniform(-delta, delta, units.shape), space.unit_min, space.unit_max)
    ds = space.actuation(units)
    t0 = time.perf_counter()
    scored = space.score(ds)
    eligible = []
    for i in range(len(ds)):
        if not (scored.batch.converged[i] and scored.value[i] < 0):
            continue
        base = scored.heuristic.base(i)
        landing = predict_landing(robot, scored.batch.positions[i], base)
        if landing.at_rest and len(landing.polygons) == 2 and set(landing.rest) == set(paper.landing):
            eligible.append((i, tuple(base), tuple(scored.heuristic.axis(i)), float(scored.value[i])))
    eligible.sort(key=lambda e: -e[3])  # gentlest first
    picked = eligible[:args.roll]
    print(json.dumps({"samples": len(ds), "eligible": len(eligible), "rolling": len(picked),
                      "score_s": round(time.perf_counter() - t0, 1)}), flush=True)
    neutral = plant_neutral(robot, paper.neutral_d, paper.start_positions)
    lab = lambda poly: None if poly is None else [robot.label(v, "fig5d") for v in poly]  # noqa: E731
    policies = [dataclasses.replace(paper, d=ds[i], name=f"sample-{i}", base=b, axis=a) for i, b, a, _ in picked]
    written = None
    for k in range(0, len(picked), 16):
        rolls = roll_batch(policies[k:k + 16], friction=FRICTION, ramp_s=RAMP_S, neutral_positions=neutral,
                           stop_at_rest=True)
        for (i, _b, _a, value), pol, r in zip(picked[k:k + 16], policies[k:k + 16], rolls):
            row = {"sample": i, "share": round(float(shares[i, 0]), 3), "heuristic_cm": round(value * 100, 2),
                   "bases": [lab(b) for b in r.bases], "screen_lands": r.lands_on(paper.landing)}
            if row["screen_lands"]:
                full = roll(pol, friction=FRICTION, ramp_s=RAMP_S)
                row.update(full_lands=full.lands_on(paper.landing), tip_s=full.tip_s,
                           distance_m=round(full.distance_m, 3))
                if row["full_lands"] and args.write and written is None:
                    written = write(space, ds[i], i, float(shares[i, 0]), value, args)
                    row["written"] = written
            print(json.dumps(row), flush=True)
    print(json.dumps({"seconds": round(time.perf_counter() - t0, 1)}))


def write(space, d, i, share, value, args) -> str:
    name = args.write.rsplit("/", 1)[-1].removesuffix(".toml")
    pol, _scored, _landing = space.policy(d, name, "mirror_pairs_m",
                                          "Table 4's DP step of the twelve-rod verified on the plant "
                                          "(benchmarks/dp_plant.py: scored with rod contact, rolled)")
    paper_value = float(space.score(load_policy("table4-mgmc-dp").d[None], count=False).value[0])
    comments = (
        "Table 4's MGMC DP policy verified on the MuJoCo plant: the paper's policy (table4-mgmc-dp, left as printed)",
        "rolls on past (2,4,6,8) onto (4,6,18,20) at friction 0.8; this one, found around it, stops on (2,4,6,8).",
        "Made by:",
        f"  python benchmarks/dp_plant.py --seed {args.seed} --samples {args.samples} --delta-cm {args.delta_cm:g} "
        f"--shares {args.shares[0]:g} {args.shares[1]:g} --roll {args.roll} --write {args.write}",
        f"on {datetime.date.today().isoformat()}: sample {i}, the paper's actuation at {share:.3f} of the way from the "
        f"12 cm neutral, each mirror pair then moved within +-{args.delta_cm:g} cm;",
        f"scored with rod contact (as `tenslab search --rod-contact`): heuristic {value * 100:+.2f} cm, the paper's "
        f"policy {paper_value * 100:+.2f} cm in the same model:",
        f"it gives up {(value - paper_value) * 100:+.2f} cm of heuristic. Verified on the plant at friction "
        f"{FRICTION:g}, ramp {RAMP_S:g} s.",
    )
    write_policy(pol, args.write, "fig5d", comments=comments)
    return args.write


if __name__ == "__main__":
    main()
