"""The native C firmware (fw-core's build) behind its pty, on tenslab's plant (`tenslab firmware serve`):
it passes the conformance suite, and what it reads is the plant's. Skipped where it cannot be built."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import serial
from conftest import note

from tenslab.drivers import Link
from tenslab.firmware.serve import Served
from tenslab.sim import SimConfig

pytest.importorskip("tenslab.firmware.build", reason="the native build (tenslab.firmware.build) is branch fw-core's")
pytestmark = pytest.mark.skipif(not (shutil.which("gcc") and shutil.which("make")), reason="needs gcc and make")


SANITIZER_REPORT = re.compile(r"AddressSanitizer|LeakSanitizer|runtime error:|UndefinedBehaviorSanitizer")


@pytest.fixture
def served(six, tmp_path):
    """The ASan+UBSan build on the plant link: any sanitizer report on its stderr fails the test."""
    lines = []
    with Served(six, SimConfig(seed=1), state_path=str(tmp_path / "fw.state"), log=lines.append,
                sanitize=True) as served:
        yield served, lines
    assert not [line for line in lines if SANITIZER_REPORT.search(line)], lines


def test_the_native_firmware_passes_the_conformance_suite(served):
    """`tenslab firmware check --port PORT` (its own process, as a lab runs it) passes every clause."""
    served, lines = served
    start = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "tenslab.cli", "firmware", "check", "--port", served.port, "--json"],
                          capture_output=True, text=True, timeout=300)
    seconds = time.monotonic() - start
    assert done.returncode == 0, done.stderr[-3000:] + "\n".join(lines)
    results = json.loads(done.stdout)
    assert [r for r in results if r["ok"] is not True] == []
    assert len(results) >= 25 and len({r["clause"] for r in results}) >= 10
    assert served.plant.requests > 100 and served.plant.errors == 0  # it sensed the plant all along, correctly
    note(f"tenslab firmware check against the native firmware (ASan+UBSan build; six-rod, relax plant, wd 1 s): "
         f"{len(results)} clauses passed in {seconds:.1f} s (the command, start to end); "
         f"plant link: {served.plant.requests} requests")


def test_the_native_firmware_reads_the_edge_lengths_of_the_plant(served):
    served, _ = served
    with Link.open(served.port, heartbeat=False) as link:
        positions = np.array(link.request("POS").values, float)
        sensed = np.array(link.request("LEN").values, float) * 1e-6
    twin = served.plant.plant.twin
    truth = twin.equilibrium(served.plant.plant.true_d(positions)).lengths
    assert np.abs(sensed - truth).max() < 5 * twin.length_noise_m + 1e-4  # the plant's shape, with its sensor noise


def test_serve_prints_the_port_first_and_ends_on_ctrl_c(tmp_path):
    env = {**os.environ, "TENSLAB_STATE_DIR": str(tmp_path)}
    # (the options of tests/test_firmware_native_e2e.py: one build of one header serves both)
    proc = subprocess.Popen([sys.executable, "-m", "tenslab.cli", "firmware", "serve", "--robot", "six-rod",
                             "--seed", "1", "--speed", "0.1", "--watchdog", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        first = proc.stdout.readline().strip()
        assert first.startswith("port: /dev/pts/"), (first, proc.stderr.read() if proc.poll() is not None else "")
        port = first.removeprefix("port: ")
        with serial.Serial(port, timeout=1) as raw:
            raw.write(b"$1 ESTOP\n")  # typed by hand: the firmware answers through the served pty
            lines = [raw.readline() for _ in range(3)]  # (after its $0 EV BOOT)
            assert any(line.startswith(b"$1 OK") for line in lines), lines
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
        assert list(tmp_path.glob("fw-native-six-rod-0001.state"))  # the firmware kept its state there
    finally:
        if proc.poll() is None:
            proc.kill()
