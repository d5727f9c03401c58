"""Round-trip latency and commands per second of the serial link, in-process and over a socket.

    python benchmarks/link.py [--requests 300] [--runs 5]

Paths: sim:// (the simulated firmware inside this process, through real pyserial) and
socket:// to `tenslab sim serve` running in a separate process (as a lab would run it).
Each row: median over the runs of the per-run median round trip, its 90th percentile, and
requests per second (one request in flight at a time, as the link works). Prints the core
count: the numbers are for comparing paths and commands on one machine, in one run.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time

import numpy as np

COMMANDS = {
    "PING": lambda driver: driver.link.request("PING"),
    "SET": lambda driver: driver.edges[0].__setattr__("target", driver.edges[0].range_m[1]),
    "SETALL": lambda driver: driver.set_all(driver.robot.d_neutral),
    "POS": lambda driver: driver.positions(),
    "measure": lambda driver: driver.measure(),  # POS + LEN + CUR + STAT
}


def time_requests(driver, command, n: int) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        command(driver)
        out[i] = time.perf_counter() - t0
    return out


def bench_path(label: str, url: str, n: int, runs: int) -> None:
    from tenslab.drivers import connect

    with connect(url, heartbeat=False) as driver:
        for name, command in COMMANDS.items():
            time_requests(driver, command, 20)  # warm up (JIT, caches)
            medians, p90s, rates = [], [], []
            for _ in range(runs):
                t = time_requests(driver, command, n)
                medians.append(np.median(t))
                p90s.append(np.percentile(t, 90))
                rates.append(n / t.sum())
            print(f"{label:<9} {name:<8} {np.median(medians) * 1e6:>10.0f} {np.median(p90s) * 1e6:>8.0f} "
                  f"{np.median(rates):>11.0f}")


def start_server(robot: str) -> tuple[subprocess.Popen, str]:
    server = subprocess.Popen([sys.executable, "-c", "from tenslab.cli import main; main()", "sim", "serve",
                               "--robot", robot, "--port", "0", "--speed", "50"],
                              stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    line = server.stderr.readline()
    return server, line.split(" on ")[1].split()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=300, help="requests per run")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--robot", default="six-rod")
    args = parser.parse_args()
    print(f"link benchmark: {args.robot}, {args.runs} runs x {args.requests} requests per command; "
          f"{os.cpu_count()} cores; Python {platform.python_version()}")
    print(f"{'path':<9} {'command':<8} {'median us':>10} {'p90 us':>8} {'requests/s':>11}")
    bench_path("sim://", f"sim://{args.robot}?speed=0.5&name=bench", args.requests, args.runs)
    server, url = start_server(args.robot)
    try:
        bench_path("socket://", url, args.requests, args.runs)
    finally:
        server.terminate()
        server.wait(timeout=10)
    print("(measure = 4 requests; SET/SETALL include the host-side range checks)")


if __name__ == "__main__":
    main()
