"""Cost of `tenslab calibrate --port "sim://six-rod?timescale=20"` (issue 13 item 5): the whole
command (58 poses x 8 readings, in a fresh process, as a person runs it) and the fit's own
share (fit_recording on the recording that session wrote, in this process, after a warm-up).

    python benchmarks/calibrate_sim.py [--timescale 20] [--runs 3]

Prints seconds, the core count and the load average: the machine's load moves absolute times,
compare the two numbers of one run.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from timing import median_time

from tenslab.calibration.fit import fit_recording
from tenslab.calibration.record import load_recording
from tenslab.robots import load_robot


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--timescale", type=float, default=20.0)
    parser.add_argument("--runs", type=int, default=3, help="fits timed (median)")
    args = parser.parse_args()
    url = f"sim://six-rod?timescale={args.timescale:g}"
    print(f"cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "cal.toml"
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "tenslab.cli", "calibrate", "--port", url, "--robot", "six-rod",
                        "--out", str(out), "--dir", str(Path(tmp) / "sessions")],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        whole = time.perf_counter() - started
        child = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = child.ru_utime + child.ru_stime  # the command's CPU seconds: what load does not stretch
        rec = load_recording(Path(tmp) / "cal.data.csv", load_robot("six-rod"))
        fit = median_time(lambda: fit_recording(rec), args.runs)
    poses = len(rec.d)
    print(f"tenslab calibrate --port {url}: {poses} poses x {rec.lengths.shape[1]} readings, "
          f"whole command {whole:.1f} s wall, {cpu:.1f} s CPU (default --settle 1 s, --ramp-speed 1 cm/s: robot time)")
    print(f"its fit alone (fit_recording, median of {args.runs}): {fit:.2f} s = {fit / whole:.0%} of the command")


if __name__ == "__main__":
    main()
