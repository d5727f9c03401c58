"""`tenslab estop` stops a run in progress on every transport (issue 10, item 2): sim:// (the
robot lives inside the run's process), socket:// (`sim serve` over TCP) and a pty. The run
is a real `tenslab run` child process; the stop goes through the port's owner lock and
control socket. Prints how long after the command the firmware latched (not asserted)."""

import json
import os
import subprocess
import sys
import threading
import time

import pytest
from click.testing import CliRunner
from runner_helpers import experiment_text, until_samples, write_experiment

from tenslab import portowner as owner
from tenslab.cli import main
from tenslab.robots import load_robot
from tenslab.sim import SimConfig, SimRobot
from tenslab.sim.server import PtyBridge, SimServer

SLOW = 'policy = "table2-mgmc-co"\nrepeat = 20'


def _child(exp_path, runs):
    env = {**os.environ, "TENSLAB_TRACE": "1"}
    return subprocess.Popen([sys.executable, "-m", "tenslab.cli", "run", str(exp_path), "--runs-dir", str(runs), "-q"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)



class LatchWatch:
    """When the firmware (in this process) latched ESTOP, looked at every millisecond."""

    def __init__(self, sim):
        self.sim, self.at = sim, None
        self._stop = threading.Event()
        threading.Thread(target=self._watch, daemon=True).start()

    def _watch(self):
        while not self._stop.wait(0.001):
            if "ESTOP" in self.sim.firmware.latches:
                self.at = time.monotonic()
                return

    def stop(self):
        self._stop.set()


def _stopped_record(runs):
    (folder,) = runs.iterdir()
    records = [json.loads(line) for line in (folder / "journal.jsonl").read_text().splitlines() if line.strip()]
    manifest = json.loads((folder / "manifest.json").read_text())
    return manifest, records


def _estop_run(tmp_path, url, sim=None):
    runs = tmp_path / "runs"
    child = _child(write_experiment(tmp_path, experiment_text(url, SLOW)), runs)
    try:
        until_samples(child, 10)
        assert owner.find_owner(url)["pid"] == child.pid  # the run holds the port
        watch = LatchWatch(sim) if sim is not None else None
        started_wall, started = time.time(), time.monotonic()
        result = CliRunner().invoke(main, ["estop", "--port", url])
        answered = time.monotonic()
        assert result.exit_code == 0, result.output
        assert "emergency stop latched" in result.output and f"sent by process {child.pid}" in result.output
        assert child.wait(timeout=60) != 0
        child.stderr.read()
    finally:
        if child.poll() is None:
            child.kill()
    manifest, records = _stopped_record(runs)
    assert manifest["status"] == "failed" and "ESTOP" in manifest["reason"]
    (stopped,) = [r for r in records if r["kind"] == "stopped"]
    assert "not by this run" in stopped["safe_state"]  # a resume will refuse to clear it
    if watch is not None:
        watch.stop()
        latched = watch.at - started
    else:  # the robot is inside the child: its first record that saw the latch bounds the time
        seen = [r for r in records if r["kind"] in ("fault", "stopped") and r.get("t", 0) >= started_wall]
        latched = seen[0]["t"] - started_wall
    return latched, answered - started


def _report(transport, latched, answered):
    print(f"\n{transport}: ESTOP latched {latched * 1000:.0f} ms after `tenslab estop` started "
          f"(the command returned after {answered * 1000:.0f} ms)")


def test_estop_stops_a_run_on_a_sim_url_inside_another_process(tmp_path):
    url = f"sim://six-rod?speed=0.2&watchdog=5&name=estop-{os.getpid()}"
    latched, answered = _estop_run(tmp_path, url)
    _report("sim:// (robot inside the run's process; bound: the run's first record seeing it)", latched, answered)


def test_estop_stops_a_run_over_tcp(tmp_path):
    sim = SimRobot(load_robot("six-rod"), SimConfig(speed=0.2, watchdog=5.0))  # a busy 2-core machine
    with SimServer(sim) as server:
        latched, answered = _estop_run(tmp_path, server.url, sim)
    _report("socket:// (sim serve)", latched, answered)


def test_estop_stops_a_run_on_a_pty(tmp_path):
    sim = SimRobot(load_robot("six-rod"), SimConfig(speed=0.2, watchdog=5.0))  # a busy 2-core machine
    with PtyBridge(sim) as bridge:
        latched, answered = _estop_run(tmp_path, bridge.path, sim)
    _report("pty (sim serve --pty)", latched, answered)


def test_estop_with_nobody_at_the_port_says_not_stopped_in_red(tmp_path):
    server = SimServer(SimRobot(load_robot("six-rod"), SimConfig()))
    url = server.url
    server.stop()  # nothing listens there any more
    result = CliRunner().invoke(main, ["estop", "--port", url, "--timeout", "0.05"], color=True)
    assert result.exit_code == 1
    assert "NOT stopped" in result.output and "\x1b[31m" in result.output and "hardware stop" in result.output
    assert len(result.output.strip().splitlines()) == 1


@pytest.mark.parametrize("command", [["probe"], ["move", "1-5=25"], ["estop"], ["estop", "--clear"]])
@pytest.mark.parametrize("url", ["bogus://x", "sokcet://127.0.0.1:7777"])
def test_an_unknown_url_scheme_is_one_line(command, url):
    result = CliRunner().invoke(main, [command[0], "--port", url, *command[1:]])
    assert result.exit_code == 1 and len(result.output.strip().splitlines()) == 1
    assert "unknown URL scheme" in result.output and url.split("://")[0] in result.output


def test_run_with_an_unknown_url_scheme_leaves_no_run_folder(tmp_path):
    runs = tmp_path / "runs"
    result = CliRunner().invoke(main, ["run", str(write_experiment(tmp_path, experiment_text("bogus://x"))),
                                       "--runs-dir", str(runs)])
    assert result.exit_code == 1 and "unknown URL scheme 'bogus://'" in result.output
    assert not runs.exists() or not any(runs.iterdir())


@pytest.mark.parametrize("value", ["0", "-1", "inf", "nan"])
def test_a_bad_timeout_is_one_line(value):
    result = CliRunner().invoke(main, ["probe", "--port", "sim://six-rod", "--timeout", value])
    assert result.exit_code == 1 and len(result.output.strip().splitlines()) == 1 and f"--timeout {value}" in result.output
