"""Resume never clears an operator's emergency stop (issue 10, item 1): the run's own stop is
told from a person's by the firmware's ESTOP count; every latch found is journalled.
Through real pyserial to `sim serve` over TCP (in this process)."""

import json

import pytest
import serial
from click.testing import CliRunner
from runner_helpers import At, experiment_text, write_experiment

from tenslab.cli import main
from tenslab.drivers.codec import encode
from tenslab.experiments.loader import load_experiment
from tenslab.robots import load_robot
from tenslab.runner import session
from tenslab.sim import SimConfig, SimRobot
from tenslab.sim.server import SimServer


@pytest.fixture
def served():
    sim = SimRobot(load_robot("six-rod"), SimConfig(speed=0.2))
    with SimServer(sim) as server:
        yield sim, server


def operator_estop(url):
    """A person's stop from another connection (an observer of the line)."""
    with serial.serial_for_url(url, timeout=0.5) as port:
        port.write(encode(1, "ESTOP"))
        assert b"$1 OK" in port.read_until(b"\n")




def latches(records):
    return [r for r in records if r["kind"] == "robot_latch"]


def test_an_operators_estop_survives_a_resume_until_a_person_clears_it(tmp_path, served):
    sim, server = served
    exp = load_experiment(write_experiment(tmp_path, experiment_text(server.url)))
    out = session.start(exp, runs_dir=tmp_path / "runs", progress=At("deformation", lambda: operator_estop(server.url)))
    assert out.status == "failed" and "ESTOP" in out.reason
    assert "not by this run" in [r for r in out.run.records() if r["kind"] == "stopped"][-1]["safe_state"]

    refused = session.resume(out.run.path)
    assert refused.status == "interrupted"
    assert "did not latch it" in refused.reason and "tenslab estop --port" in refused.reason and "--clear" in refused.reason
    (found,) = [r for r in latches(refused.run.records()) if r.get("action")]
    assert found["action"] == "refused" and "ESTOP" in found["latches"] and "person" in found["why"]
    assert "ESTOP" in sim.firmware.latches  # still stopped
    commands = sim.firmware.stats.motion_commands

    cleared = CliRunner().invoke(main, ["estop", "--port", server.url, "--clear"])
    assert cleared.exit_code == 0, cleared.output
    done = session.resume(out.run.path)
    assert done.status == "completed", done.reason
    assert sim.firmware.stats.motion_commands > commands


def test_the_runs_own_estop_is_cleared_by_a_resume_and_journalled(tmp_path, served):
    sim, server = served
    exp = load_experiment(write_experiment(tmp_path, experiment_text(server.url, retries=0)))
    out = session.start(exp, runs_dir=tmp_path / "runs", progress=At("deformation", lambda: sim.unplug(4.0)))
    assert out.status == "failed" and "ESTOP" in sim.firmware.latches
    (own,) = [r for r in latches(out.run.records()) if r.get("event") == "own_estop"]
    resumed = session.resume(out.run.path)
    assert resumed.status == "completed", resumed.reason
    (found,) = [r for r in latches(resumed.run.records()) if r.get("action")]
    assert found["action"] == "cleared" and "ESTOP" in found["latches"] and found["estops"] == own["estops"]


def test_a_stop_after_the_runs_own_is_a_persons_and_is_not_cleared(tmp_path, served):
    sim, server = served
    exp = load_experiment(write_experiment(tmp_path, experiment_text(server.url, retries=0)))
    out = session.start(exp, runs_dir=tmp_path / "runs", progress=At("deformation", lambda: sim.unplug(4.0)))
    assert out.status == "failed"
    operator_estop(server.url)  # a person presses it again (already latched: the count still grows)
    refused = session.resume(out.run.path)
    assert refused.status == "interrupted" and "1 emergency stop(s) since this run's own" in refused.reason


def test_a_resume_with_nothing_left_to_do_does_not_touch_the_robot(tmp_path, served):
    sim, server = served
    exp = load_experiment(write_experiment(tmp_path, experiment_text(server.url)))
    out = session.start(exp, runs_dir=tmp_path / "runs")
    assert out.status == "completed"
    manifest_path = out.run.path / "manifest.json"
    manifest = json.loads(manifest_path.read_text())  # as a kill after the last step, before the finishing writes
    manifest_path.write_text(json.dumps(manifest | {"status": "interrupted"}))
    operator_estop(server.url)
    connections = sim.stats.connections
    resumed = session.resume(out.run.path)
    assert resumed.status == "completed", resumed.reason
    assert sim.stats.connections == connections and "ESTOP" in sim.firmware.latches
