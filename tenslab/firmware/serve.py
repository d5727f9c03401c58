"""`tenslab firmware serve`: the reference firmware as a process behind a pty, on tenslab's plant.

    with Served(robot, physics="relax", seed=1) as served:   # builds if needed
        served.port                                            # /dev/pts/N: open it with --port

The plant link (sim/plantlink.py) serves the robot's `Plant` on a Unix socket in a private
folder; the firmware process gets `--plant PATH --state PATH` and prints `port: /dev/pts/N`
as its first stdout line. Its stderr lines go to `log` as they come. Closing ends the
firmware (SIGTERM, then SIGKILL after a grace period), then the plant.

Targets: `native` (firmware/src/linux, built by tenslab.firmware.build); `avr`, the
ATmega2560 image (firmware/src/avr) run in simavr by firmware/simavr's harness, on the same
plant link and state (its EEPROM). Each is an entry of COMMANDS: a function giving the
process's command line.
"""

from __future__ import annotations

import os
import select
import subprocess
import threading
import time

from ..errors import TenslabError

START_TIMEOUT_S = 20.0  # the firmware's first line comes after its HELLO and first SENSE to the plant
STOP_GRACE_S = 3.0


def _native_command(robot, config, plant_path: str, state_path: str, sanitize: bool = False) -> list[str]:
    try:
        from .build import build
    except ImportError:  # tenslab.firmware.build is branch fw-core's
        raise TenslabError("the native firmware build (tenslab.firmware.build) is not part of this tenslab") from None
    binary = build(robot, sanitize=sanitize, seed=config.seed, speed=config.speed,
                   watchdog_ms=round(config.watchdog * 1000), imu=config.imu, sensors=config.sensors)
    return [str(binary), "--plant", plant_path, "--state", state_path]


def _avr_command(robot, config, plant_path: str, state_path: str) -> list[str]:
    """The ATmega2560 image in simavr: the harness (firmware/simavr) loads the ELF, runs it at
    real time behind its own pty and is the plant link's client, EEPROM kept in the state file."""
    from .build import AVR_ELF, build
    harness = build(robot, target="avr", seed=config.seed, speed=config.speed,
                    watchdog_ms=round(config.watchdog * 1000), imu=config.imu, sensors=config.sensors)
    return [str(harness), "--plant", plant_path, "--state", state_path, str(harness.parent / AVR_ELF)]


COMMANDS = {"native": _native_command, "avr": _avr_command}


class Served:
    """The plant link and one firmware process; a context manager."""

    def __init__(self, robot, config=None, *, target: str = "native", state_path: str | None = None, log=None,
                 sanitize: bool = False):
        from ..sim import SimConfig
        if target not in COMMANDS:
            raise TenslabError(f"--target {target!r}: known targets are {', '.join(COMMANDS)}")
        if sanitize and target != "native":
            raise TenslabError(f"sanitize: only the native target has an ASan+UBSan build, not {target!r}")
        self.robot, self.config, self.target = robot, config or SimConfig(), target
        self.sanitize = sanitize  # the ASan+UBSan build (tests: a report lands in `log`)
        self._relay_thread: threading.Thread | None = None
        self.state_path = state_path or default_state_path(robot.name, self.config.seed, target)
        self.log = log or (lambda line: None)
        self.plant = None
        self.process: subprocess.Popen | None = None
        self.port: str | None = None

    def start(self) -> "Served":
        from ..sim.plantlink import PlantLink
        self.plant = PlantLink(self.robot, self.config).start()
        try:
            extra = {"sanitize": True} if self.sanitize else {}  # (other targets' commands take no such option)
            argv = COMMANDS[self.target](self.robot, self.config, self.plant.path, self.state_path, **extra)
            self.process = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                            stderr=subprocess.PIPE, text=True, bufsize=1,
                                            start_new_session=True)  # Ctrl-C is ours to pass on
            self._relay_thread = threading.Thread(target=self._relay, name="tenslab-fw-stderr", daemon=True)
            self._relay_thread.start()
            self.port = self._first_line()
        except BaseException:
            self.stop()
            raise
        return self

    def _first_line(self) -> str:
        """`port: /dev/pts/N`, the firmware's first stdout line (it has said HELLO to the plant by then)."""
        ready, _, _ = select.select([self.process.stdout], [], [], START_TIMEOUT_S)
        line = self.process.stdout.readline().strip() if ready else ""
        if not line.startswith("port: "):
            code = self.process.poll()
            raise TenslabError(f"the {self.target} firmware did not start: first line {line!r}"
                               + (f", exit {code}" if code is not None else f" after {START_TIMEOUT_S:g} s"))
        return line.removeprefix("port: ")

    def _relay(self) -> None:
        for line in self.process.stderr:
            self.log(line.rstrip("\n"))

    def exited(self) -> int | None:
        return None if self.process is None else self.process.poll()

    def stop(self) -> None:
        """Terminate the firmware (it ends cleanly on SIGTERM), then close the plant."""
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self._relay_thread is not None:  # its last words (a sanitizer's exit report) reach `log`
            self._relay_thread.join(STOP_GRACE_S)
        if self.plant is not None:
            self.plant.stop()
            self.plant = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def default_state_path(robot_name: str, seed: int, target: str) -> str:
    """Where a served firmware keeps what a board keeps in EEPROM (boot count, ESTOP latch, estops),
    beside `tenslab sim serve`'s boot counters."""
    from ..sim.server import state_dir
    return os.path.join(state_dir(), f"fw-{target}-{robot_name}-{seed:04d}.state")


def wait_until_exit(served: Served, poll_s: float = 0.2) -> int:
    """Run until the firmware exits on its own (its exit code) or Ctrl-C (KeyboardInterrupt)."""
    while True:
        code = served.exited()
        if code is not None:
            return code
        time.sleep(poll_s)
