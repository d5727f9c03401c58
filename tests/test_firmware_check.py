"""The conformance suite (`tenslab firmware check`): it passes against the simulated firmware and
catches each firmware double (tests/firmware_doubles.py) by the clause it breaks. Everything
through real pyserial (sim://, and socket:// to a SimServer)."""

import json
import time

import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)
from click.testing import CliRunner
from conftest import note
from firmware_doubles import DOUBLES, serve

from tenslab.cli import main
from tenslab.drivers import Link
from tenslab.firmware.check import check_port

pytestmark = pytest.mark.usefixtures("fresh_sims")


def test_check_passes_against_the_simulated_firmware_and_leaves_it_released_and_still():
    url = sim_url(speed=0.05)
    start = time.monotonic()
    result = CliRunner().invoke(main, ["firmware", "check", "--port", url, "--json"])
    seconds = time.monotonic() - start
    assert result.exit_code == 0, result.output
    results = json.loads(result.stdout)
    assert len(results) >= 25 and all(r["ok"] is True for r in results)
    assert {"clause", "name", "ok", "seen"} == set(results[0])
    assert {r["clause"] for r in results} >= {"Frames", "Reply cache", "Typing by hand", "Heartbeat and watchdog",
                                              "Latches, emergency stop, CLEAR", "Motion: SET, SETALL, HOLD"}
    note(f"firmware check against sim:// (six-rod, wd 1 s): {len(results)} clauses passed in {seconds:.1f} s")
    with Link.open(url, heartbeat=False) as link:  # as found after a boot: acknowledged, released, held
        status = link.request("STAT").fields
        assert (status["latch"], status["mv"]) == ("-", "0")


def test_a_robot_found_stopped_is_left_stopped_and_motion_clauses_are_not_run():
    url = sim_url(speed=0.05, watchdog=0.5)
    with Link.open(url, heartbeat=False) as link:
        link.request("ESTOP")
        estops = link.request("STAT").fields["estops"]
    results = check_port(url)
    skipped = [r for r in results if r.ok is None]
    assert skipped and all("never clears a latch it did not raise" in r.seen for r in skipped)
    assert {r.clause for r in skipped} >= {"Reply cache", "Motion: SET, SETALL, HOLD", "Heartbeat and watchdog"}
    assert all(r.ok for r in results if r.ok is not None)
    with Link.open(url, heartbeat=False) as link:
        status = link.request("STAT").fields
    assert "ESTOP" in status["latch"].split(",") and status["estops"] == estops  # never cleared, never counted


@pytest.mark.parametrize("double", DOUBLES, ids=lambda d: d.__name__)
def test_each_firmware_double_fails_the_clause_it_breaks(double, six):
    with serve(double, six) as (url, sim):
        results = check_port(url)
        failed = {r.clause for r in results if r.ok is False}
        assert double.clause in failed, [(r.clause, r.name, r.seen) for r in results if r.ok is not True]
        firmware = sim.firmware
        assert not firmware.motion.driven(sim.firmware_time()).any()  # never left moving


def test_the_suite_imports_the_drivers_only_never_the_simulator():
    import subprocess
    import sys
    code = ("import sys, tenslab.firmware.check; "
            "assert not [m for m in sys.modules if m.startswith('tenslab.sim')], 'tenslab.sim imported'")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).returncode == 0


def test_a_stop_pressed_during_the_check_is_never_cleared(six):
    from firmware_doubles import StopPressedDuringCheck
    with serve(StopPressedDuringCheck, six) as (url, sim):
        results = check_port(url)
        firmware = sim.firmware
        assert "ESTOP" in firmware.latches and firmware.clears >= 2
        assert not firmware.motion.driven(sim.firmware_time()).any()
    assert not [r for r in results if r.ok is False]  # not the firmware's fault ...
    skipped = [r for r in results if r.ok is None]  # ... but nothing moves or clears after it
    assert skipped and all("did not raise" in r.seen and "left latched" in r.seen for r in skipped)
    assert skipped[-1].clause == "Heartbeat and watchdog"
