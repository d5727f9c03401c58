"""`tenslab run` (Table 3) on the two simulated robots: wall time and the error table.

    python benchmarks/run_physics.py [--repeats 3]

For physics=relax (the twin relaxed by tenslab's solver, free-floating) and physics=mujoco
(the MuJoCo plant: standing on the floor under its weight) and for the prediction scenes
`form-finding` and `standing`, runs the shipped table3 experiment as a whole process
(`tenslab run FILE --port sim://six-rod?seed=1&speed=0.1&physics=P`), `--repeats` times, and
prints the median wall time, the error of the deformation stage over the 24 edges (max,
mean %, beside the paper's 5.25 % max) and the ratio mujoco / relax of the wall times. This
is the measurement behind `tenslab run`'s default robot (docs/rolling.md, "The run default").
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PAPER_MAX_PERCENT = 5.25  # docs/paper.md "Validation on hardware (Table 3)": the largest error of the hardware against the prediction
PORT = "sim://six-rod?seed=1&speed=0.1&physics={physics}"


def experiment_file(folder: Path, scene: str) -> Path:
    from tenslab.experiments.loader import experiment_path
    text = experiment_path("table3").read_text()
    path = folder / f"table3-{scene}.toml"
    path.write_text(text.replace('model = "form-finding"', f'model = "{scene}"'))
    return path


def deformation_errors(run_folder: Path) -> list[float]:
    """error_percent of the last comparison of the deformation stage in the run's journal."""
    rows = [json.loads(line) for line in (run_folder / "journal.jsonl").read_text().splitlines() if line]
    found = [r for r in rows if r["kind"] == "comparison" and r["stage"] == "deformation"]
    if not found:
        raise SystemExit(f"no deformation comparison in {run_folder}")
    return found[-1]["error_percent"]


def one_run(tenslab: str, exp: Path, physics: str, runs: Path, name: str) -> tuple[float, list[float]]:
    t0 = time.perf_counter()
    subprocess.run([tenslab, "run", str(exp), "--port", PORT.format(physics=physics), "--runs-dir", str(runs),
                    "--name", name, "-q"], check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    folder = next(p for p in runs.iterdir() if p.is_dir() and name in p.name)
    return wall, deformation_errors(folder)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    tenslab = str(Path(sys.executable).with_name("tenslab"))
    print(f"cores: {os.cpu_count()}, repeats: {args.repeats} (median wall time of whole `tenslab run` processes)")
    print("| scene | physics | wall s (median) | max error % | mean error % | paper max % |")
    print("|---|---|---|---|---|---|")
    walls = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        n = 0
        for scene in ("form-finding", "standing"):
            exp = experiment_file(folder, scene)
            for physics in ("relax", "mujoco"):
                times = []
                for _ in range(args.repeats):  # alternate nothing: one scene/physics pair at a time
                    n += 1
                    wall, errors = one_run(tenslab, exp, physics, folder / "runs", f"bench{n:03d}")
                    times.append(wall)
                walls[scene, physics] = statistics.median(times)
                print(f"| {scene} | {physics} | {walls[scene, physics]:.2f} | {max(errors):.2f} | "
                      f"{statistics.fmean(errors):.2f} | {PAPER_MAX_PERCENT} |", flush=True)
    for scene in ("form-finding", "standing"):
        ratio = walls[scene, "mujoco"] / walls[scene, "relax"]
        print(f"{scene}: mujoco / relax wall time = {ratio:.2f}x (the default rule: within 1.5x)")


if __name__ == "__main__":
    main()
