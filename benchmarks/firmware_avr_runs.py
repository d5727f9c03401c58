"""The lab's commands against the ATmega2560 image in simavr (issue 20 item 3), each through
`tenslab firmware serve --target avr`'s port as a lab would run them:

    python benchmarks/firmware_avr_runs.py [--only roll,estop,calibrate] [--repeats N] [--target avr|native]

  roll       tenslab run forward-roll on the MuJoCo plant (seed 1, actuators at 0.1 m/s, set down
             on the first policy's base 2,7,9 as the runner does for sim://)
  estop      tenslab estop during a Table 3 run (another process, holding the port), the latch
             read back, then tenslab estop --clear (a person's unconditional clear)
  calibrate  tenslab calibrate --robot six-rod on the relax plant (seed 1, 0.1 m/s; the short
             schedule of tests/test_firmware_native_e2e.py, --repeats readings a pose)

Prints each command's exit status, wall time and outcome, and how well simavr kept real
time meanwhile (the harness's pacing line), with the core count and load average.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import sys
import tempfile
import threading
import time

from click.testing import CliRunner

from tenslab.cli import main as cli
from tenslab.firmware.serve import Served
from tenslab.robots import load_robot
from tenslab.sim import SimConfig


class Pacing:
    def __init__(self):
        self.lines, self.cond = [], threading.Condition()

    def add(self, line):
        with self.cond:
            self.lines.append(line)
            self.cond.notify_all()

    def window(self, pid) -> str:
        with self.cond:
            start = len(self.lines)
            os.kill(pid, signal.SIGUSR1)
            self.cond.wait_for(lambda: any(x.startswith("pacing window") for x in self.lines[start:]), 5)
            found = [x for x in self.lines[start:] if x.startswith("pacing window")]
            return found[0].removeprefix("pacing window: ") if found else "(no pacing line)"


TARGET = ["avr"]  # --target: the native build for comparison


def serve(config, folder, name):
    pacing = Pacing()
    served = Served(load_robot("six-rod"), config, target=TARGET[0], state_path=os.path.join(folder, name + ".state"),
                    log=pacing.add).start()
    pacing.window(served.process.pid)
    return served, pacing


def invoke(args):
    start = time.monotonic()
    result = CliRunner().invoke(cli, args)
    return result, time.monotonic() - start


def roll(folder):
    served, pacing = serve(SimConfig(seed=1, speed=0.1, physics="mujoco", base="2,7,9"), folder, "roll")
    try:
        result, seconds = invoke(["run", "forward-roll", "--port", served.port, "--runs-dir", folder, "-q"])
        window = pacing.window(served.process.pid)
    finally:
        served.stop()
    status = re.search(r"status: \*\*(\w+)\*\*", result.output)
    print(f"forward-roll, MuJoCo plant, AVR image: exit {result.exit_code}, status "
          f"{status.group(1) if status else '?'}, {seconds:.1f} s; simavr {window}")
    for line in result.output.splitlines():
        if re.search(r"Stances in turn|Error % over|status:", line):
            print("   ", line.strip()[:240])


def estop(folder):
    """A Table 3 run in its own process holds the port; tenslab estop reaches the firmware through it."""
    import subprocess

    from tenslab.drivers import connect
    served, pacing = serve(SimConfig(), folder, "estop")
    try:
        run = subprocess.Popen([sys.executable, "-m", "tenslab.cli", "run", "--port", served.port, "--runs-dir", folder,
                                "-q"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        time.sleep(8)  # well into the run: ramping or settling
        result, seconds = invoke(["estop", "--port", served.port])
        out, _ = run.communicate(timeout=60)
        status = re.search(r"status: \*\*(\w+)\*\*", out)
        robot = load_robot("six-rod")
        with connect(served.port, robot) as driver:
            latched = driver.status()
        said = result.output.strip().splitlines()
        print(f"tenslab estop during a Table 3 run (another process holding the port): exit {result.exit_code} in "
              f"{seconds * 1000:.0f} ms ({said[-1] if said else ''}); the run ended exit {run.returncode}, status "
              f"{status.group(1) if status else '?'}; then latches {latched.latches}, estops {latched.estops}, "
              f"moving {bool(latched.moving.any())}")
        result, seconds = invoke(["estop", "--port", served.port, "--clear"])
        with connect(served.port, robot) as driver:
            after = driver.status()
        print(f"tenslab estop --clear: exit {result.exit_code} in {seconds * 1000:.0f} ms; latches now {after.latches}; "
              f"simavr {pacing.window(served.process.pid)}")
    finally:
        served.stop()


def calibrate(folder, repeats):
    from tenslab.calibration.files import load_calibration
    served, pacing = serve(SimConfig(seed=1, speed=0.1), folder, "calibrate")
    out = os.path.join(folder, "cal.toml")
    try:
        result, seconds = invoke(["calibrate", "--port", served.port, "--robot", "six-rod", "--out", out,
                                  "--random", "3", "--holdout-random", "2", "--repeats", str(repeats),
                                  "--ramp-speed", "100", "--settle", "0.1", "--dir", os.path.join(folder, "calibrations")])
        window = pacing.window(served.process.pid)
    finally:
        served.stop()
    fit = load_calibration(out).doc["fit"] if result.exit_code == 0 else None
    print(f"tenslab calibrate (relax plant, seed 1, short schedule, {repeats} readings a pose): exit {result.exit_code}, "
          f"{seconds:.1f} s" + (f", held-out rms {fit['rms_holdout_nominal_m'] * 1e3:.2f} mm nominal -> "
                                f"{fit['rms_holdout_calibrated_m'] * 1e3:.2f} mm calibrated" if fit else "")
          + f"; simavr {window}")
    if not fit:
        print(result.output[-1500:])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--only", default="roll,estop,calibrate")
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--target", choices=["avr", "native"], default="avr")
    args = parser.parse_args(argv)
    TARGET[0] = args.target
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory(prefix="tenslab-avr-runs-") as folder:
        for what in args.only.split(","):
            {"roll": lambda: roll(folder), "estop": lambda: estop(folder),
             "calibrate": lambda: calibrate(folder, args.repeats)}[what]()
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
