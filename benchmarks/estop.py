"""How long a person's `tenslab estop` takes, from its process starting to the firmware's latch.

    python benchmarks/estop.py [--tries 30]

A `tenslab sim serve` robot in this process (so its latch is watched every millisecond), on
socket:// and on a pty. For each transport:

* "through the owner": a child process holds the port as a run does (`Link.open(own=True)`,
  heartbeat on) and the stop goes through its control socket;
* "owner frozen" (socket:// only): the same child SIGSTOP'd, so the estop waits 0.5 s for it
  and then sends ESTOP over a second connection;
* "nobody holds it" (socket:// only): the estop opens the port itself (imports the drivers).

Each try starts `python -m tenslab.cli estop --port URL` as a new process (interpreter start
included, what a person waits for), records when the firmware latched, then the holder
clears the latch for the next try. Prints p50/p95/worst per case with the load average and
the core count, and the interpreter's bare start-up and the estop path's imports for scale.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import time

HOLDER = """
import sys
from tenslab.drivers import Link
with Link.open(sys.argv[1], own=True) as link:   # as a run holds it: owner lock, control socket, heartbeat
    print("ready", flush=True)
    for line in sys.stdin:                        # "clear": the next try starts unlatched
        link.request("CLEAR")
        print("cleared", flush=True)
"""


def _latched_after(sim, started: float, limit: float = 10.0) -> float:
    while time.monotonic() - started < limit:
        if "ESTOP" in sim.firmware.latches:
            return time.monotonic() - started
        time.sleep(0.0005)
    raise RuntimeError("ESTOP never latched")


def _one(sim, url: str) -> float:
    started = time.monotonic()
    person = subprocess.Popen([sys.executable, "-m", "tenslab.cli", "estop", "--port", url],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    latched = _latched_after(sim, started)
    if person.wait(timeout=30) != 0:
        raise RuntimeError(f"tenslab estop failed: {person.stderr.read()}")
    return latched


def _clear(holder, sim) -> None:
    if holder is None:
        with sim._cond:  # nobody holds the port: the benchmark clears the latch itself
            sim.firmware.latches.discard("ESTOP")
        return
    holder.stdin.write("clear\n")
    holder.stdin.flush()
    assert holder.stdout.readline().strip() == "cleared"


def _case(make_server, tries: int, how: str) -> list[float]:
    from tenslab.robots import load_robot
    from tenslab.sim import SimConfig, SimRobot
    sim = SimRobot(load_robot("six-rod"), SimConfig(watchdog=30.0))  # a frozen holder must not trip it
    with make_server(sim) as server:
        url = getattr(server, "url", None) or server.path
        holder = None
        if how != "nobody holds it":
            holder = subprocess.Popen([sys.executable, "-c", HOLDER, url], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, text=True)
            assert holder.stdout.readline().strip() == "ready"
        times = []
        try:
            for _ in range(tries):
                if how == "owner frozen":
                    os.kill(holder.pid, signal.SIGSTOP)
                times.append(_one(sim, url))
                if how == "owner frozen":
                    os.kill(holder.pid, signal.SIGCONT)
                    time.sleep(0.2)  # it takes the late request too
                _clear(holder, sim)
        finally:
            if holder is not None:
                os.kill(holder.pid, signal.SIGCONT)
                holder.kill()
                holder.wait()
    return times


def _seconds(*args) -> float:
    started = time.monotonic()
    subprocess.run([sys.executable, *args], check=True)
    return time.monotonic() - started


def _p(times: list[float], q: float) -> float:
    ordered = sorted(times)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def main() -> None:
    from tenslab.sim.server import PtyBridge, SimServer
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tries", type=int, default=30)
    tries = parser.parse_args().tries
    load = os.getloadavg()
    print(f"cores: {os.cpu_count()}, tries: {tries}, python {sys.version.split()[0]}, "
          f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    bare = [_seconds("-c", "pass") for _ in range(10)]
    path = [_seconds("-c", "import tenslab.cli, tenslab.cli.estop_cmd, tenslab.portowner, tenslab.simstate")
            for _ in range(10)]
    print(f"python start-up: median {statistics.median(bare) * 1000:.0f} ms; with the estop path's imports "
          f"(click, tenslab.cli, estop_cmd, portowner): median {statistics.median(path) * 1000:.0f} ms")
    cases = [("socket://", SimServer, "through the owner"), ("pty", PtyBridge, "through the owner"),
             ("socket://", SimServer, "owner frozen"), ("socket://", SimServer, "nobody holds it")]
    for name, make, how in cases:
        times = _case(make, tries, how)
        print(f"{name:<10} {how:<18} latched after p50 {_p(times, 0.5) * 1000:5.0f} ms, "
              f"p95 {_p(times, 0.95) * 1000:5.0f} ms, worst {max(times) * 1000:5.0f} ms")
    load = os.getloadavg()
    print(f"load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
