"""The reference firmware's ATmega2560 image (firmware/src/avr) in simavr (firmware/simavr's
harness), at real wire time behind the harness's own pty: it builds and fits the board, answers
tenslab's driver over real pyserial, keeps ESTOP in its EEPROM, passes the conformance suite,
and runs the paper's Table 3 within its 5.25 % max error on the relax plant. Skipped, saying
which Debian packages are missing, where avr-gcc, avr-libc or simavr are not installed."""

import os
import re
import signal
import statistics
import subprocess
import threading
import time

import numpy as np
import pytest
from conftest import note

from tenslab.drivers import connect
from tenslab.errors import TenslabError
from tenslab.firmware import build as fwbuild
from tenslab.robots import load_robot
from tenslab.sim import SimConfig

MISSING = fwbuild.avr_missing()
pytestmark = pytest.mark.skipif(MISSING is not None, reason=f"ATmega2560 image not testable here: {MISSING}")

RAM_BYTES, FLASH_BYTES = 8192, 256 * 1024
# Timing results count only while simavr kept real time: on a busy machine the harness is
# descheduled, falls behind and catches up unpaced, stretching wire and watchdog times. A
# timing check that fails while the harness reports a worst lag above LAG_OK_S is run again
# (at most TRIES times), saying so; one that fails while it kept time fails.
LAG_OK_S = 0.020
TRIES = 3
PACING = re.compile(r"pacing (\w+): simulated ([0-9.]+) s in ([0-9.]+) s of wall time \(simulated/wall ([0-9.]+)\); "
                    r"more than 5 ms behind for ([0-9.]+) s, at worst ([0-9.]+) ms behind")


class Pacing:
    """How well the harness kept real time over a window (its `pacing` stderr line)."""

    def __init__(self, line: str):
        m = PACING.search(line)
        assert m, f"not a pacing line: {line!r}"
        self.simulated, self.wall, self.ratio = float(m.group(2)), float(m.group(3)), float(m.group(4))
        self.late_s, self.worst_s = float(m.group(5)), float(m.group(6)) / 1000

    @property
    def kept_time(self) -> bool:
        return self.worst_s <= LAG_OK_S

    def __str__(self):
        return (f"simulated/wall {self.ratio:.4f} over {self.wall:.1f} s, worst lag {self.worst_s * 1000:.0f} ms, "
                f"{self.late_s:.2f} s more than 5 ms behind")


class Stderr:
    """The harness's stderr lines, collected as they come; pacing() asks for a window's report."""

    def __init__(self):
        self.lines: list[str] = []
        self.cond = threading.Condition()

    def add(self, line: str) -> None:
        with self.cond:
            self.lines.append(line.rstrip("\n"))
            self.cond.notify_all()

    def follow(self, stream) -> None:
        threading.Thread(target=lambda: [self.add(line) for line in stream], daemon=True).start()

    def pacing(self, pid: int, timeout: float = 5.0) -> Pacing:
        """The window since the last call (SIGUSR1 to the harness)."""
        with self.cond:
            start = len(self.lines)
            os.kill(pid, signal.SIGUSR1)
            end = time.monotonic() + timeout
            while True:
                for line in self.lines[start:]:
                    if line.startswith("pacing window"):
                        return Pacing(line)
                left = end - time.monotonic()
                assert left > 0, f"no pacing line from the harness in {timeout} s: {self.lines[start:]}"
                self.cond.wait(left)


def paced(pid: int, err: Stderr, attempt, what: str):
    """attempt() -> (ok, result, text) run until ok, or TRIES times while the harness fell
    behind real time; the last result, its pacing and how many tries it took."""
    err.pacing(pid)  # a window from here
    for k in range(1, TRIES + 1):
        ok, result, text = attempt()
        pacing = err.pacing(pid)
        if ok:
            return result, pacing, k
        if pacing.kept_time or k == TRIES:
            pytest.fail(f"{what}: {text} (try {k} of {TRIES}; the harness {pacing})")
        note(f"{what}: failed while the harness fell behind real time ({pacing}): {text}; trying again")


@pytest.fixture(scope="module")
def harness():
    return fwbuild.build("six-rod", target="avr")


class Harness:
    """The simavr harness with the stand-in plant (each edge's length is its actuator's)."""

    def __init__(self, harness, state):
        self.proc = subprocess.Popen([str(harness), "--state", str(state), str(harness.parent / fwbuild.AVR_ELF)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        first = self.proc.stdout.readline()
        match = re.fullmatch(r"port: (/dev/pts/\d+)\n", first)
        assert match, f"first line {first!r}"
        self.port = match.group(1)
        self.err = Stderr()
        self.err.follow(self.proc.stderr)

    def stop(self) -> Pacing:
        """SIGTERM; the whole run's pacing."""
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=10)
        time.sleep(0.1)  # the last lines
        assert self.proc.returncode == 0, self.err.lines
        return Pacing(next(line for line in self.err.lines if line.startswith("pacing run")))


@pytest.fixture
def avr(harness, tmp_path):
    started = []

    def start():
        h = Harness(harness, tmp_path / "eeprom")
        started.append(h)
        return h

    yield start
    for h in started:
        if h.proc.poll() is None:
            h.stop()


def test_the_image_builds_for_the_atmega2560_and_leaves_half_its_ram_free(harness):
    elf = harness.parent / fwbuild.AVR_ELF
    out = subprocess.run(["avr-size", str(elf)], capture_output=True, text=True, check=True).stdout
    text, data, bss = (int(v) for v in out.splitlines()[1].split()[:3])
    flash, ram = text + data, data + bss
    assert ram <= RAM_BYTES // 2, f"RAM used {ram} of {RAM_BYTES}: less than half free"
    assert flash <= FLASH_BYTES
    assert (harness.parent / "tenslab-fw.hex").read_text().startswith(":")  # what avrdude flashes
    note(f"ATmega2560 image (six-rod): flash {flash} of {FLASH_BYTES} bytes, RAM {ram} of {RAM_BYTES} "
         f"({RAM_BYTES - ram} free, {100 * (RAM_BYTES - ram) / RAM_BYTES:.1f} %)")


def test_a_robot_of_more_than_24_channels_is_refused_for_the_board():
    with pytest.raises(TenslabError, match="twelve-rod has 48 channels; .* drives at most 24"):
        fwbuild.build("twelve-rod", target="avr")


def test_the_harness_answers_hello_through_the_driver_and_estop_survives_a_restart(avr):
    h = avr()
    start = time.monotonic()
    with connect(h.port, load_robot("six-rod")) as robot:
        seconds = time.monotonic() - start
        hello = robot.link.hello
        assert hello["fw"].endswith("+avr") and hello["rev"] == "2" and hello["ch"] == "24"
        m = robot.measure()
        assert np.allclose(m.edge_lengths, m.units * 1e-6, atol=2e-4)  # the stand-in plant: an edge is its actuator
        robot.link.request("ESTOP")  # (an ER reply raises FirmwareError)
        status = robot.status()
        assert "ESTOP" in status.latches and status.estops == 1
    h.stop()
    h = avr()  # the same EEPROM file: a reset keeps the stop and its count
    with connect(h.port, load_robot("six-rod")) as robot:
        status = robot.status()
        assert "ESTOP" in status.latches and status.estops == 1 and status.boot == 2
    note(f"AVR image behind the harness's pty: HELLO ... connected in {seconds:.2f} s; ESTOP kept over a restart")


def test_a_settle_poll_fits_the_runners_50_ms_at_115200_baud(avr):
    """The runner's default poll_s (50 ms) holds for its settle poll (LEN, STAT) against the
    image at 115200 baud; its full reading (measure(): POS, LEN, CUR, STAT, IMU) cannot."""
    from tenslab.experiments.schema import SECTIONS
    from tenslab.runner.robot import DriverRobot
    poll_s = next(k.default for k in SECTIONS["settle"] if k.name == "poll_s")
    h = avr()
    with connect(h.port, load_robot("six-rod")) as driver:
        runner = DriverRobot(driver)

        def attempt():
            polls, reads = [], []
            for _ in range(10):
                start = time.perf_counter()
                runner.poll()
                polls.append(time.perf_counter() - start)
                start = time.perf_counter()
                runner.read()
                reads.append(time.perf_counter() - start)
            poll, read = statistics.median(polls), statistics.median(reads)
            return poll < poll_s < read, (poll, read), f"settle poll {poll * 1000:.1f} ms, full reading {read * 1000:.1f} ms"

        (poll, read), pacing, tries = paced(h.proc.pid, h.err, attempt, "settle poll against the AVR image")
    note(f"AVR image at 115200 baud: settle poll (LEN, STAT) {poll * 1000:.1f} ms median, full reading (POS, LEN, "
         f"CUR, STAT, IMU) {read * 1000:.1f} ms (poll_s {poll_s * 1000:.0f} ms; try {tries}; harness {pacing})")


@pytest.fixture(scope="module")
def served(harness, tmp_path_factory):
    from tenslab.firmware.serve import Served
    state = tmp_path_factory.mktemp("avr-served") / "state"
    err = Stderr()
    with Served(load_robot("six-rod"), SimConfig(), target="avr", state_path=str(state), log=err.add) as s:
        s.err = err
        yield s


def test_the_conformance_suite_passes_against_the_image(served):
    """`tenslab firmware check --port PORT` (its own process, as a lab runs it) passes every clause."""
    import json
    import sys

    def attempt():
        start = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "tenslab.cli", "firmware", "check", "--port", served.port, "--json"],
                              capture_output=True, text=True, timeout=300)
        seconds = time.monotonic() - start
        results = json.loads(done.stdout) if done.stdout.strip() else []
        failed = [(r["clause"], r["name"], r["seen"]) for r in results if r["ok"] is not True]
        ok = done.returncode == 0 and len(results) >= 25 and not failed
        return ok, (len(results), seconds), f"exit {done.returncode}, {len(results)} clauses, not passed: {failed}" + (
            "" if results else f"; {done.stderr[-1500:]}")

    (n, seconds), pacing, tries = paced(served.process.pid, served.err, attempt, "firmware check against the AVR image")
    assert served.plant.requests > 100 and served.plant.errors == 0  # it sensed the plant all along, correctly
    note(f"tenslab firmware check --port against the AVR image: {n} clauses passed in {seconds:.1f} s (the command, "
         f"start to end; try {tries}; harness {pacing}); plant link: {served.plant.requests} requests")


def test_table3_runs_on_the_image_within_the_papers_max_error(served, tmp_path):
    from click.testing import CliRunner

    from tenslab.cli import main
    served.err.pacing(served.process.pid)  # a window from here
    start = time.monotonic()
    result = CliRunner().invoke(main, ["run", "--port", served.port, "--runs-dir", str(tmp_path), "-q"])
    seconds = time.monotonic() - start
    pacing = served.err.pacing(served.process.pid)
    assert result.exit_code == 0, f"{result.output} (harness {pacing})"
    found = re.search(r"Error % over every deformation measured: max ([0-9.]+)", result.output)
    assert found, result.output
    assert float(found.group(1)) <= 5.25
    assert "status: **completed**" in result.output
    faults = re.search(r"(\d+) faults?", result.output)
    note(f"Table 3 on the AVR image (relax plant): max error {found.group(1)} % in {seconds:.1f} s "
         f"({faults.group(0) if faults else 'no faults line'}; harness {pacing})")

ARDUINO_AVR = "/usr/share/arduino/hardware/arduino/avr"  # Debian's arduino-core-avr: the IDE's own core
IDE_FLAGS = ["-Os", "-w", "-flto", "-fno-fat-lto-objects", "-ffunction-sections", "-fdata-sections", "-mmcu=atmega2560",
             "-DF_CPU=16000000L", "-DARDUINO=10807", "-DARDUINO_AVR_MEGA2560", "-DARDUINO_ARCH_AVR"]


def test_the_arduino_sketch_builds_as_the_ide_builds_it_and_runs_in_the_harness(harness, tmp_path):
    """`tenslab firmware sketch` writes a folder the Arduino IDE builds: compiled here with the
    IDE's flags, the .ino as C++ with Arduino.h before it, and linked against the Arduino core
    (Debian's arduino-core-avr, where installed) as the IDE links it; the image answers HELLO."""
    from pathlib import Path

    from click.testing import CliRunner

    from tenslab.cli import main
    result = CliRunner().invoke(main, ["firmware", "sketch", "--robot", "six-rod", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    ino = Path(result.output.strip())
    folder = ino.parent
    assert ino.name == "tenslab_fw.ino" and folder.name == "tenslab_fw"
    build = tmp_path / "build"
    build.mkdir()
    core = Path(ARDUINO_AVR) / "cores" / "arduino"
    include = [f"-I{core}", f"-I{Path(ARDUINO_AVR) / 'variants' / 'mega'}"] if core.is_dir() else []
    objects = []

    def cc(compiler, source, extra=()):
        out = build / (source.name + ".o")
        subprocess.run([compiler, "-c", *IDE_FLAGS, *extra, *include, f"-I{folder}", "-o", str(out), str(source)],
                       check=True, capture_output=True, text=True)
        return str(out)

    for c in sorted(folder.glob("*.c")):  # (the folder alone: the IDE builds a copy of it elsewhere)
        objects.append(cc("avr-gcc", c, ["-std=gnu11"]))
    if core.is_dir():
        cpp = build / "tenslab_fw.ino.cpp"  # what the IDE's builder makes of the .ino
        cpp.write_text("#include <Arduino.h>\n#line 1 \"tenslab_fw.ino\"\n" + ino.read_text())
        objects.append(cc("avr-g++", cpp, ["-std=gnu++11", "-fno-exceptions", "-fno-threadsafe-statics"]))
        core_objects = [cc("avr-gcc", f, ["-std=gnu11"]) for f in sorted(core.glob("*.c"))]
        # (Debian's core 1.8.7 expects the IDE's avr-gcc 7, whose float.h gives C++ DECIMAL_DIG: 9 for
        # the AVR's 32-bit double)
        core_objects += [cc("avr-g++", f, ["-std=gnu++11", "-fno-exceptions", "-fno-threadsafe-statics", "-DDECIMAL_DIG=9"])
                         for f in sorted(core.glob("*.cpp"))]
        subprocess.run(["avr-gcc-ar", "rcs", str(build / "core.a"), *core_objects], check=True)
    elf = build / "tenslab_fw.ino.elf"
    subprocess.run(["avr-gcc", "-w", "-Os", "-flto", "-fuse-linker-plugin", "-Wl,--gc-sections", "-mmcu=atmega2560",
                    "-o", str(elf), *objects, *([str(build / "core.a")] if core.is_dir() else []), "-lm"],
                   check=True, capture_output=True, text=True)
    symbols = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    assert not re.search(r" (setup|loop|millis|_ZN14HardwareSerial\w*)$", symbols, re.M)  # none of the core linked
    proc = subprocess.Popen([str(harness), str(elf)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = re.fullmatch(r"port: (/dev/pts/\d+)\n", proc.stdout.readline()).group(1)
        with connect(port, load_robot("six-rod")) as robot:
            assert robot.link.hello["fw"].endswith("+avr") and robot.link.hello["robot"] == "six-rod"
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
    size = subprocess.run(["avr-size", str(elf)], capture_output=True, text=True, check=True).stdout.splitlines()[1]
    text, data, bss = (int(v) for v in size.split()[:3])
    linked = "linked with arduino-core-avr" if core.is_dir() else "no Arduino core installed: linked alone"
    note(f"Arduino sketch built with the IDE's flags ({linked}): flash {text + data}, RAM {data + bss} bytes; "
         f"HELLO answered in the harness")
