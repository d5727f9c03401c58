"""What a search's verification on the plant costs: batched rolls against one at a time
against the plant's raw step rate.

    python benchmarks/verify.py [--batch 64] [--repeats 3] [--threads 0]

Candidates: table2-mgmc-co with every edge moved by up to +-1 cm (seeded; an MGMC
generation's spread around its best), rolled at friction 0.8, 5 s ramp, 4 s settle from
(2,7,9), as `tenslab search ... --verify plant` rolls them. Measured (median of --repeats
runs after a warm-up):

* raw: mj_step on one plant, the first candidate's roll in one call (no readings, no ramp);
* one at a time: `roll` of each candidate in turn (one MjData, readings every 10 ms);
* batch: `roll_batch` of all of them on MuJoCo's thread pool (mujoco.batch.Batch, one MjData
  per simulation), full length, and with stop_at_rest (the screen `--verify` uses: a
  simulation stops once it has stood still on a polygon for 1 s after the ramp).

Prints the core count and the load average beside the figures: on a shared machine they
move with what else runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import mujoco
import numpy as np

from tenslab.physics.rolling import _dropped, plant_neutral, roll, roll_batch
from tenslab.policies import load_policy


def candidates(n: int, seed: int = 1):
    pol = load_policy("table2-mgmc-co")
    rng = np.random.default_rng(seed)
    robot = pol.robot
    return [dataclasses.replace(pol, name=f"candidate-{k}",
                                d=np.clip(pol.d + rng.uniform(-0.01, 0.01, pol.d.shape), robot.d_min, robot.d_max))
            for k in range(n)]


CPU = {}  # label -> median CPU seconds of the process (every thread), beside the wall time


def median_of(fn, repeats, label=None):
    times, cpu, out = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    if label:
        CPU[label] = float(np.median(cpu))
    return float(np.median(times)), out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=64, help="candidates rolled")
    ap.add_argument("--one-by-one", type=int, default=8, help="candidates rolled one at a time (the per-roll figure)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="MuJoCo batch threads (0: every CPU)")
    args = ap.parse_args()
    pols = candidates(args.batch)
    pol = pols[0]
    neutral = plant_neutral(pol.robot, pol.neutral_d, pol.start_positions)
    print(f"cores: {os.cpu_count()}; load average at start {os.getloadavg()[0]:.1f}; batch {args.batch}, "
          f"threads {args.threads or os.cpu_count()}, repeats {args.repeats}")

    # raw: the first candidate's roll without readings: set down as `roll` sets it, the whole
    # actuation at once, 19,000 steps (a roll's 9.5 s) in one mj_step call
    plant, _, _ = _dropped(pol, None, 0.8, 5.0, 4.0, None, neutral, None)
    start = plant.data.qpos.copy(), plant.data.qvel.copy(), plant.data.time
    plant.set_actuation(pol.d)
    nraw = 19_000

    def raw():
        plant.data.qpos[:], plant.data.qvel[:], plant.data.time = start
        mujoco.mj_step(plant.model, plant.data, nstep=nraw)
    raw()
    t_raw, _ = median_of(raw, args.repeats)
    rate = nraw / t_raw
    print(f"raw mj_step: {rate:,.0f} steps/s on one core ({plant.model.opt.timestep * 1e3:g} ms steps: "
          f"{rate * plant.model.opt.timestep:.1f}x real time)")

    single = pols[:args.one_by_one]
    t_one, rolls_one = median_of(lambda: [roll(p, neutral_positions=neutral) for p in single], args.repeats, "one")
    steps = rolls_one[0].sim_seconds / plant.model.opt.timestep
    per_roll = t_one / len(single)
    print(f"one at a time: {per_roll:.3f} s a roll ({steps:,.0f} steps: {steps / per_roll:,.0f} steps/s, "
          f"{steps / per_roll / rate:.2f} of raw); {args.batch} rolls would take {per_roll * args.batch:.1f} s")

    t_full, rolls_full = median_of(lambda: roll_batch(pols, neutral_positions=neutral, nthread=args.threads),
                                   args.repeats, "full")
    same = all(a.bases == b.bases and a.tip_s == b.tip_s and a.distance_m == b.distance_m
               for a, b in zip(rolls_one, rolls_full))
    print(f"batch, full length: {t_full:.2f} s for {args.batch} rolls ({t_full / args.batch:.3f} s a roll, "
          f"{args.batch * steps / t_full:,.0f} steps/s, {per_roll * args.batch / t_full:.2f}x one at a time); "
          f"the first {len(single)} identical to one at a time: {same}")

    t_screen, rolls_screen = median_of(lambda: roll_batch(pols, neutral_positions=neutral, nthread=args.threads,
                                                          stop_at_rest=True), args.repeats, "screen")
    sim = sum(r.sim_seconds for r in rolls_screen) / len(rolls_screen)
    agree = sum(a.rest_base is not None and b.rest_base is not None and set(a.rest_base) == set(b.rest_base)
                and a.at_rest == b.at_rest for a, b in zip(rolls_full, rolls_screen))
    print(f"batch, stop at rest (--verify's screen): {t_screen:.2f} s for {args.batch} rolls ({sim:.1f} s simulated "
          f"a roll against {rolls_full[0].sim_seconds:.1f}; {per_roll * args.batch / t_screen:.2f}x one at a time); "
          f"rest base as the full roll's: {agree} of {args.batch}")
    print(f"CPU seconds a roll (all threads): one at a time {CPU['one'] / len(single):.3f}, batch full "
          f"{CPU['full'] / args.batch:.3f}, batch screened {CPU['screen'] / args.batch:.3f}")
    lands = sum(r.lands_on(pol.landing) for r in rolls_full)
    print(f"of the {args.batch} candidates {lands} come to rest on (2,9,11) as the file's landing; "
          f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
