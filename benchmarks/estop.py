"""How long `tenslab estop` takes to latch the firmware while another process drives the robot.

    python benchmarks/estop.py [--tries 5]

A `tenslab sim serve` robot (in this process, so the latch can be watched every ms) on
socket:// and on a pty; a `tenslab move` child holds the port (a slow 10 cm ramp); then
`tenslab estop --port ...` runs (a) as a new process, interpreter start included, and (b)
in this process through click (the command itself). Prints the median and the worst of
each over the tries, with the core count: compare in one run, absolute times are noisy.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

from click.testing import CliRunner


def _latched_after(sim, started: float, limit: float = 30.0) -> float:
    while time.monotonic() - started < limit:
        if "ESTOP" in sim.firmware.latches:
            return time.monotonic() - started
        time.sleep(0.001)
    raise RuntimeError("ESTOP never latched")


def _one(make_server, in_process: bool) -> float:
    from tenslab import portowner
    from tenslab.cli import main
    from tenslab.robots import load_robot
    from tenslab.sim import SimConfig, SimRobot
    sim = SimRobot(load_robot("six-rod"), SimConfig(speed=0.2))
    with make_server(sim) as server:
        url = getattr(server, "url", None) or server.path
        mover = subprocess.Popen([sys.executable, "-m", "tenslab.cli", "move", "--port", url, "--ramp-speed", "0.5",
                                  "1-5=20"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            for line in mover.stderr:
                if line.startswith("moving"):
                    break
            assert portowner.find_owner(url) is not None
            started = time.monotonic()
            if in_process:
                CliRunner().invoke(main, ["estop", "--port", url])
            else:
                subprocess.Popen([sys.executable, "-m", "tenslab.cli", "estop", "--port", url],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            return _latched_after(sim, started)
        finally:
            mover.kill()
            mover.wait()


def main() -> None:
    from tenslab.sim.server import PtyBridge, SimServer
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tries", type=int, default=5)
    tries = parser.parse_args().tries
    print(f"cores: {os.cpu_count()}, tries: {tries}, python {sys.version.split()[0]}")
    for name, make in (("socket://", SimServer), ("pty", PtyBridge)):
        for in_process in (True, False):
            times = [_one(make, in_process) for _ in range(tries)]
            how = "the command (in this process)" if in_process else "a new tenslab process"
            print(f"{name:<10} {how:<32} median {statistics.median(times) * 1000:7.0f} ms, worst {max(times) * 1000:7.0f} ms")


if __name__ == "__main__":
    main()
