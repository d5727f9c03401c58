"""What a run costs: the main job end to end, and the runner's own overhead per sample.

    python benchmarks/runner.py [--repeats 3]

* `tenslab run` (the shipped Table 3 on the simulated six-rod) as a whole process, wall time;
* one durable journal append (write + flush + fsync) of a sample record;
* the rerun dashboard's handling of one sample (72 scalars) and of one measured shape (the
  least-squares fit to the measured lengths);
* one robot reading through the serial stack (sim://, POS + LEN + CUR + STAT).

Prints medians of several runs and the core count. The settle loop polls every
settle.poll_s (50 ms in table3): the overhead per sample must stay well below that.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from timing import median_time  # noqa: E402  (the benchmarks' one timing helper)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    from tenslab.experiments.loader import load_experiment
    from tenslab.runner.dashboard import Dashboard
    from tenslab.runner.store import RUNNING, RunFolder

    print(f"cores: {os.cpu_count()}, repeats: {args.repeats} (medians)")
    with tempfile.TemporaryDirectory() as tmp:
        tenslab = Path(sys.executable).with_name("tenslab")
        wall = median_time(lambda: subprocess.run([str(tenslab), "run", "--runs-dir", tmp, "-q"], check=True,
                                                  stdout=subprocess.DEVNULL), args.repeats)
        print(f"tenslab run (Table 3 on the simulated six-rod, whole process): {wall:.2f} s")

        exp = load_experiment("table3")
        edges = exp.robot.edge_names()
        run = RunFolder.create(Path(tmp) / "bench", "bench", {"experiment": {"name": "b"}, "edges": edges,
                                                              "status": RUNNING}, exp.text)
        run.open_journal()
        rng = np.random.default_rng(0)
        sample = {"unit": "1.1.1", "stage": "deformation", "phase": "settle", "poll": 1,
                  **{k: rng.uniform(0.3, 0.45, 24) for k in ("commanded_m", "predicted_m", "measured_m",
                                                             "error_percent", "predicted_tension_N")}}
        append = median_time(lambda: run.append("sample", **sample), max(50, args.repeats))
        print(f"journal append + fsync of one sample: {append * 1e3:.2f} ms")
        run.release()

        from tenslab.policies import load_policy
        from tenslab.relax import relax
        policy = load_policy("table2-mgmc-co")
        shape = relax(exp.robot, policy.d, policy.start_positions)[0]
        board = Dashboard(Path(tmp) / "b.rrd", exp.robot, None, "form-finding", recording_id="bench")
        board.handle({"seq": 1, "kind": "prediction", "t": time.time(), "positions_m": shape.positions.tolist(),
                      "tensions_N": shape.tensions.tolist(), "stage": "deformation"})
        record = {"seq": 2, "kind": "sample", "t": time.time(), "phase": "settle",
                  "predicted_m": shape.lengths.tolist(), "error_percent": [1.0] * 24,
                  "measured_m": (shape.lengths * (1 + rng.normal(0, 0.01, 24))).tolist()}
        per_sample = median_time(lambda: board.handle(record), max(20, args.repeats))
        print(f"dashboard, one sample (72 scalars): {per_sample * 1e3:.2f} ms")
        measure = dict(record, phase="measure")
        per_shape = median_time(lambda: board.handle(measure), max(10, args.repeats))
        print(f"dashboard, one measured sample (scalars + shape fitted to the lengths): {per_shape * 1e3:.2f} ms")
        board.close()

    from tenslab.runner.robot import DriverRobot
    robot = DriverRobot.open("sim://six-rod?seed=1&name=bench", exp.robot)
    read = median_time(robot.read, max(20, args.repeats))
    robot.close()
    print(f"one robot reading over sim:// (POS, LEN, CUR, STAT): {read * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
