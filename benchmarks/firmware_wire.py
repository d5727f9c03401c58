"""Wire time of the runner's readings against a firmware (issue 20 item 4): each reading verb,
RobotDriver.measure() (POS, LEN, CUR, STAT and IMU: the runner's measure-phase reading,
DriverRobot.read), the runner's settle poll (DriverRobot.poll: LEN and STAT), and command
latency (a SETALL of 24 values, the ramp's unit).

    python benchmarks/firmware_wire.py [--target avr|native|sim] [--runs 5] [--samples 20] [--port URL]

--target serves the six-rod's firmware on the relax plant (tenslab firmware serve) for the run;
--port measures a firmware already serving. Prints the median of each run and the median of
the runs' medians (ms), the core count and the load average, and for the AVR image how well
simavr kept real time meanwhile (the harness's pacing line): its times are wire times (simavr
times the UART at 115200 baud, 11 bits a byte), the native and sim:// ones are the host's own.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import time

import numpy as np

from tenslab.drivers import connect
from tenslab.robots import load_robot


def _timed(fn, samples: int) -> list[float]:
    out = []
    for _ in range(samples):
        start = time.perf_counter()
        fn()
        out.append((time.perf_counter() - start) * 1000.0)
    return out


def measure_port(url: str, runs: int, samples: int, robot) -> dict[str, list[float]]:
    from tenslab.runner.robot import DriverRobot
    driver = connect(url, robot)
    runner = DriverRobot(driver)
    link = driver.link
    d = np.array(driver.measure().d)
    cases = {
        "PING": lambda: link.request("PING"),
        "POS": lambda: link.request("POS"),
        "LEN": lambda: link.request("LEN"),
        "CUR": lambda: link.request("CUR"),
        "STAT": lambda: link.request("STAT"),
        "IMU": lambda: link.request("IMU"),
        "measure()": driver.measure,
        "runner read": runner.read,
        "settle poll": runner.poll,
        "SETALL (24)": lambda: driver.set_all(d),
    }
    medians: dict[str, list[float]] = {k: [] for k in cases}
    try:
        for _ in range(runs):
            for name, fn in cases.items():
                medians[name].append(statistics.median(_timed(fn, samples)))
    finally:
        driver.close()
    return medians


def main(argv=None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--target", choices=["avr", "native", "sim"], default="avr")
    parser.add_argument("--port", default=None, help="a firmware already serving (overrides --target)")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--samples", type=int, default=20)
    args = parser.parse_args(argv)
    robot = load_robot("six-rod")
    served, said = None, []
    if args.port:
        url, what = args.port, args.port
    elif args.target == "sim":
        url, what = "sim://six-rod?seed=0", "sim://six-rod"
    else:
        from tenslab.firmware.serve import Served
        from tenslab.sim import SimConfig
        served = Served(robot, SimConfig(), target=args.target, log=said.append,
                        state_path=os.path.join("/tmp", f"tenslab-wire-{args.target}-{os.getpid()}.state")).start()
        url, what = served.port, f"{args.target} firmware ({served.port})"
    try:
        if served is not None and args.target == "avr":
            os.kill(served.process.pid, signal.SIGUSR1)  # the harness's pacing window starts here
        medians = measure_port(url, args.runs, args.samples, robot)
        if served is not None and args.target == "avr":
            os.kill(served.process.pid, signal.SIGUSR1)
            time.sleep(0.5)
    finally:
        if served is not None:
            served.stop()
    pacing = [line for line in said if line.startswith("pacing window")]
    if pacing:  # how well simavr kept real time while it was measured
        print("simavr " + pacing[-1].removeprefix("pacing window: "))
    print(f"{what}: six-rod, {args.runs} runs x {args.samples} samples; {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"{'reading':<14} {'median ms':>10}   per-run medians")
    for name, values in medians.items():
        print(f"{name:<14} {statistics.median(values):10.1f}   " + " ".join(f"{v:.1f}" for v in values))
    return 0


if __name__ == "__main__":
    sys.exit(main())
