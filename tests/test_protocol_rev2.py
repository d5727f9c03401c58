"""Protocol v1 revision 2 (issue 18 item 1): the conditional CLEAR, 12 STALE, the reply cache,
and tenslab's three check-then-clear places, against a firmware double in which a person
presses stop right after the firmware answered STAT. Through real pyserial (sim:// and the
TCP server)."""

import time

import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)
from click.testing import CliRunner
from runner_helpers import experiment_text, write_experiment

import tenslab.sim
from tenslab.calibration.schedule import build_schedule
from tenslab.cli import main
from tenslab.drivers import Link, connect
from tenslab.drivers.codec import encode
from tenslab.drivers.errors import StaleClear
from tenslab.drivers.ports import open_port
from tenslab.errors import TenslabError
from tenslab.experiments.loader import load_experiment
from tenslab.robots import load_robot
from tenslab.runner import calibration, session
from tenslab.sim import SimConfig, SimRobot
from tenslab.sim.firmware import Firmware, Session
from tenslab.sim.server import SimServer

pytestmark = pytest.mark.usefixtures("fresh_sims")


# -- the doubles ---------------------------------------------------------------------------------
class StopAfterStat(Firmware):
    """The simulated firmware, except that a person presses stop (`$1 ESTOP` typed at a terminal
    of its own) right after the firmware answered the `nth` STAT since `arm()`: the worst moment
    for a host that reads STAT, decides and then clears."""

    person_stops, _countdown = 0, 0

    def arm(self, nth: int = 1) -> None:
        self._countdown = nth

    def _stat(self, args, t):
        fields = super()._stat(args, t)  # the reply is made: what the host will decide on
        self._countdown -= 1
        if self._countdown == 0:
            self.feed(b"$1 ESTOP\n", t, Session(observer=True))
            self.person_stops += 1
        return fields


class Revision1(Firmware):
    """A firmware of before revision 2: no rev= in HELLO, only the bare CLEAR."""

    def _hello(self, args, t):
        return [f for f in super()._hello(args, t) if not f.startswith("rev=")]

    def _clear(self, args, t):
        if args:
            return super()._clear(["too", "many", "args"], t)  # 2 SYNTAX, as revision 1 answers
        return super()._clear(args, t)


def install(sim: SimRobot, cls):
    """Replace a simulated robot's firmware (before any host connected) with `cls`."""
    sim.firmware = cls(sim.robot, sim.config, sim.firmware_time())
    return sim.firmware


def sim_with(cls, watchdog=30, **options):
    url = sim_url(watchdog=watchdog, **options)
    return url, install(tenslab.sim.attach(url), cls)


# -- byte-exact: the new CLEAR forms, STALE, the cache ----------------------------------------------
class Wire:
    """A raw pyserial port to a fresh simulated robot: bytes in, one reply line out."""

    def __init__(self, **options):
        self.url = sim_url(watchdog=30, **options)
        self.port = open_port(self.url)
        self.port.timeout = 1.0
        self.firmware = tenslab.sim.attach(self.url).firmware

    def __call__(self, data: bytes) -> bytes:
        self.port.write(data)
        return self.port.read_until(b"\n")

    def stat(self, frame_id: int = 99) -> dict:
        line = self(encode(frame_id, "STAT")).decode()
        return dict(f.split("=", 1) for f in line.split("*")[0].split()[2:])


@pytest.fixture
def wire():
    w = Wire()
    yield w
    w.port.close()


def test_hello_says_revision_2(wire):
    assert wire(b"$1 HELLO*7DF0\n") == (b"$1 OK proto=1 rev=2 robot=six-rod ch=24 fw=tenslab-sim/0.1.0 "
                                        b"sn=SIM-six-rod-0000 boot=1 wd=30000 wdmode=hold maxlen=512 imu=1*2597\n")


def test_the_conditional_clear_clears_what_it_names_at_the_count_it_names(wire):
    assert wire(b"$30 CLEAR RESET 0*AE0A\n") == b"$30 OK latch=-*32D5\n"
    assert wire(b"$31 ESTOP*72A2\n") == b"$31 OK*CBF6\n"
    assert wire(b"$32 CLEAR ESTOP 0*8936\n") == b"$32 ER 12 STALE estops=1 latch=ESTOP*336C\n"  # a stop came
    assert wire.stat()["latch"] == "ESTOP"  # nothing cleared
    assert wire(b"$33 CLEAR ESTOP 1*37EB\n") == b"$33 OK latch=-*374A\n"
    assert wire.stat()["latch"] == "-"


def test_the_conditional_clear_leaves_the_latches_it_does_not_name(wire):
    wire(encode(2, "ESTOP"))
    assert wire(encode(3, "CLEAR", "RESET", 1)) == encode(3, "OK", "latch=ESTOP")
    assert wire(encode(4, "CLEAR", "ESTOP,RESET", 1)) == encode(4, "OK", "latch=-")  # RESET named again: fine


@pytest.mark.parametrize("args, detail", [
    (("ESTOP,BOGUS", "1"), "not-latches:ESTOP,BOGUS allowed:ESTOP,WDOG,FAULT,RESET"),
    (("ESTOP,", "0"), "not-latches:ESTOP, allowed:ESTOP,WDOG,FAULT,RESET"),
    (("ESTOP", "-1"), "not-a-count:-1 allowed:0..4294967295"),
    (("ESTOP", "4294967296"), "not-a-count:4294967296 allowed:0..4294967295"),
    (("ESTOP", "1e3"), "not-a-count:1e3 allowed:0..4294967295"),
    (("ESTOP",), "expected-0-or-2-arguments got-1")])
def test_a_malformed_conditional_clear_is_2_syntax_and_clears_nothing(wire, args, detail):
    assert wire(encode(5, "CLEAR", *args)) == encode(5, "ER", 2, "SYNTAX", *detail.split())
    assert wire.stat()["latch"] == "RESET"


def test_the_largest_count_is_a_count(wire):
    assert wire(encode(6, "CLEAR", "RESET", 4294967295)) == encode(6, "ER", 12, "STALE", "estops=0", "latch=RESET")


def test_a_retried_estop_is_counted_once_and_still_stops(wire):
    frame = encode(7, "ESTOP")
    assert wire(frame) == wire(frame) == b"$7 OK*9B9F\n"
    assert wire.stat()["estops"] == "1"
    wire(encode(8, "CLEAR"))  # a person clears (empties the cache) ...
    wire(encode(9, "ESTOP"))  # ... a stop (count 2); its retry after a conditional clear:
    assert wire(encode(10, "CLEAR", "ESTOP", 2)) == encode(10, "OK", "latch=-")
    assert wire(encode(9, "ESTOP")) == encode(9, "OK")  # the cache was emptied: a new stop ...
    status = wire.stat()
    assert status["latch"] == "ESTOP" and status["estops"] == "3"  # ... latched and counted


def test_a_repeated_estop_still_latches_when_it_is_answered_from_the_cache(wire):
    frame = encode(11, "ESTOP")
    wire(frame)
    wire.firmware.latches.discard("ESTOP")  # a firmware that lost the latch in between (not counted)
    assert wire(frame) == encode(11, "OK")
    status = wire.stat()
    assert status["latch"] == "ESTOP,RESET" and status["estops"] == "1"


def test_a_repeated_set_is_answered_from_the_cache_and_not_carried_out_again(wire):
    wire(encode(1, "CLEAR", "RESET", 0))
    set_frame = encode(12, "SET", 0, 250000)
    assert wire(set_frame) == b"$12 OK*14A9\n"
    assert wire(encode(13, "HOLD")) == encode(13, "OK")  # stopped where it is, short of 250000
    assert wire(set_frame) == b"$12 OK*14A9\n"  # the late twin of the SET
    assert wire.stat()["mv"] == "0"  # it did not start moving again
    assert wire.firmware.stats.motion_commands == 1
    other = encode(12, "SET", 0, 260000)  # the same id with another body is a new command
    assert wire(other) == encode(12, "OK") and wire.firmware.stats.motion_commands == 2


def test_a_successful_clear_empties_the_cache(wire):
    set_frame = encode(14, "SET", 0, 250000)
    assert wire(set_frame) == encode(14, "ER", 9, "RESET", "CLEAR-first")  # refused, and cached
    assert wire(encode(15, "CLEAR", "RESET", 0)) == encode(15, "OK", "latch=-")
    assert wire(set_frame) == encode(14, "OK")  # carried out now: the refusal was forgotten
    assert wire(encode(15, "CLEAR", "RESET", 0)) == encode(15, "OK", "latch=-")  # the clear's own twin: cached
    assert wire.firmware.stats.motion_commands == 1


@pytest.mark.parametrize("between", [b"$1 HELLO*7DF0\n", encode(13, "BYE")])
def test_a_new_host_session_is_never_answered_from_the_last_ones_cache(wire, between):
    wire(encode(1, "CLEAR", "RESET", 0))
    set_frame = encode(12, "SET", 0, 250000)
    wire(set_frame)
    wire(between)  # one host's session ends / the next one's starts (a pty: one line, ids from 1 again)
    assert wire(set_frame) == encode(12, "OK")
    assert wire.firmware.stats.motion_commands == 2  # carried out: not a twin of the other session's


def test_a_failed_conditional_clear_keeps_the_cache(wire):
    estop = encode(16, "ESTOP")
    wire(estop)
    assert wire(encode(17, "CLEAR", "ESTOP", 0)).startswith(b"$17 ER 12 STALE")
    assert wire(estop) == encode(16, "OK") and wire.stat()["estops"] == "1"  # still answered from the cache


def test_estop_typed_twice_without_checksum_counts_twice(wire):
    assert wire(b"$1 ESTOP\n") == wire(b"$1 ESTOP\n") == b"$1 OK*BC06\n"
    assert wire.stat()["estops"] == "2"


def test_reads_are_answered_again_and_the_cache_keeps_the_last_four(wire):
    wire(encode(1, "CLEAR", "RESET", 0))
    frames = [encode(20 + i, "SET", 0, 250000 + i) for i in range(5)]
    for frame in frames:
        wire(frame)
    assert wire.firmware.stats.motion_commands == 5
    wire(frames[-1])  # in the cache
    assert wire.firmware.stats.motion_commands == 5
    wire(frames[0])  # the oldest of five: gone from a cache of four, carried out again
    assert wire.firmware.stats.motion_commands == 6
    assert wire.stat(40)["bad"] == "0" and wire.stat(40)["bad"] == "0"  # a read twice: answered twice


# -- the double: a person's stop right after STAT, in tenslab's three places ----------------------
def test_a_stop_during_the_boot_acknowledgement_survives_and_the_connect_says_so():
    url, firmware = sim_with(StopAfterStat)
    firmware.arm(1)  # connect: HELLO, CHAN x 24, STAT (RESET the only latch) -> the person's stop -> CLEAR
    with pytest.raises(StaleClear) as raised:
        connect(url)
    assert firmware.person_stops == 1
    assert {"ESTOP", "RESET"} <= firmware.latches and firmware.stats.estops == 1
    text = str(raised.value)
    assert "an emergency stop arrived" in text and "stays latched" in text and f"--port {url} --clear" in text
    with Link.open(url, heartbeat=False) as link:  # and a second connection still finds it
        assert link.request("STAT").fields["latch"] == "ESTOP,RESET"


def test_the_boot_acknowledgement_clears_reset_when_no_stop_comes():
    url, firmware = sim_with(StopAfterStat)
    with connect(url) as driver:
        assert driver.status().latches == () and firmware.stats.estops == 0


@pytest.fixture
def served_double():
    sim = SimRobot(load_robot("six-rod"), SimConfig(speed=0.2))
    firmware = install(sim, StopAfterStat)
    with SimServer(sim) as server:
        yield sim, firmware, server


def test_a_stop_during_a_resumes_check_survives_and_the_resume_says_so(tmp_path, served_double):
    sim, firmware, server = served_double
    exp = load_experiment(write_experiment(tmp_path, experiment_text(server.url, retries=0)))
    # the run's own stop (a cable pulled): the one case a resume clears an ESTOP
    out = session.start(exp, runs_dir=tmp_path / "runs",
                        progress=_At("deformation", lambda: sim.unplug(4.0)))
    assert out.status == "failed" and "ESTOP" in sim.firmware.latches
    own = firmware.stats.estops
    while sim.clock() < sim._unplugged_until:  # the cable back in
        time.sleep(0.05)
    firmware.arm(2)  # the resume's connect reads STAT (1), then prepare's check (2) -> the person's stop
    commands = firmware.stats.motion_commands
    resumed = session.resume(out.run.path)
    assert firmware.person_stops == 1
    assert resumed.status == "interrupted", resumed.reason
    assert "an emergency stop arrived" in resumed.reason and "stays latched" in resumed.reason
    assert "ESTOP" in firmware.latches and firmware.stats.estops == own + 1
    assert firmware.stats.motion_commands == commands  # nothing moved
    (found,) = [r for r in resumed.run.records() if r["kind"] == "robot_latch" and r.get("action")]
    assert found["action"] == "refused" and found["estops"] == own and "arrived" in found["why"]


def test_a_stop_during_a_calibration_resumes_check_survives_and_the_person_is_told(tmp_path):
    url, firmware = sim_with(StopAfterStat, watchdog=0.3)
    folder = _calibration_folder(url, tmp_path)
    with connect(url) as driver:
        _trip_the_watchdog(driver)  # what a killed attempt leaves: WDOG
        firmware.arm(1)
        with pytest.raises(TenslabError) as raised:
            calibration.prepare(folder, driver, url)
        assert firmware.person_stops == 1
        assert "ESTOP" in firmware.latches and "WDOG" in firmware.latches  # the stop and what it refused
    assert "an emergency stop arrived" in str(raised.value) and "nothing was moved" in str(raised.value)
    (latch,) = [r for r in folder.records() if r["kind"] == "latch"]
    assert latch["action"].startswith("refused: an emergency stop arrived")


def test_a_calibration_resume_clears_the_watchdog_when_no_stop_comes(tmp_path):
    url, firmware = sim_with(StopAfterStat, watchdog=0.3)
    folder = _calibration_folder(url, tmp_path)
    with connect(url) as driver:
        _trip_the_watchdog(driver)
        calibration.prepare(folder, driver, url)
        assert driver.status().latches == ()
    assert [r["action"] for r in folder.records() if r["kind"] == "latch"] == ["cleared"]


def _calibration_folder(url, tmp_path):
    robot = load_robot("six-rod")
    folder = calibration.create(robot, build_schedule(robot, n_random=1, seed=1), {"port": url}, tmp_path)
    folder.open_journal()
    folder.start_attempt(port=url, resumed=True, done=0)
    return folder


def _trip_the_watchdog(driver) -> None:
    """The host goes silent (its heartbeat paused) until the firmware latches WDOG."""
    driver.link.pause_heartbeat()
    time.sleep(0.6)  # twice the watchdog's 0.3 s of silence (any request would feed it)
    assert "WDOG" in driver.status().latches


class _At:
    def __init__(self, stage, action):
        self.stage, self.action, self.fired = stage, action, False

    def handle(self, r):
        if not self.fired and r["kind"] == "sample" and r.get("stage") == self.stage and r.get("phase") == "settle":
            self.fired = True
            self.action()


# -- a firmware without revision 2: tenslab clears nothing on its own --------------------------------
def test_on_a_revision_1_firmware_the_boot_stays_latched_and_the_driver_says_why():
    url, firmware = sim_with(Revision1)
    with connect(url) as driver:
        assert driver.status().latches == ("RESET",)
        assert "lacks the conditional clear" in driver.notice and f"tenslab estop --port {url} --clear" in driver.notice
        assert "lacks the conditional clear" in driver.latch_message(driver.status())


def test_on_a_revision_1_firmware_a_run_clears_nothing_and_says_who_clears(tmp_path):
    sim = SimRobot(load_robot("six-rod"), SimConfig(speed=0.2))
    firmware = install(sim, Revision1)
    with SimServer(sim) as server:
        exp = load_experiment(write_experiment(tmp_path, experiment_text(server.url)))
        out = session.start(exp, runs_dir=tmp_path / "runs")
        assert out.status == "failed" and "error 9 RESET" in out.reason  # the boot was left latched ...
        assert "lacks the conditional clear" in out.reason and f"tenslab estop --port {server.url} --clear" in out.reason
        assert firmware.stats.motion_commands == 0
        resumed = session.resume(out.run.path)  # ... and a resume clears nothing either
        assert resumed.status == "interrupted" and "lacks the conditional clear" in resumed.reason
        assert "RESET" in firmware.latches and firmware.stats.motion_commands == 0


def test_on_a_revision_1_firmware_a_calibration_resume_clears_nothing(tmp_path):
    url, firmware = sim_with(Revision1, watchdog=0.3)
    folder = _calibration_folder(url, tmp_path)
    with connect(url) as driver:
        driver.clear()  # a person acknowledged the boot (the bare CLEAR)
        _trip_the_watchdog(driver)
        with pytest.raises(TenslabError, match="lacks the conditional clear"):
            calibration.prepare(folder, driver, url)
        assert "WDOG" in driver.status().latches


# -- tenslab estop says "latched" only when STAT shows it --------------------------------------------
class ForgetsItsStop(Firmware):
    """A broken firmware: it answers ESTOP and latches nothing."""

    def _estop(self, args, t):
        self.stats.estops += 1
        return []


def test_estop_does_not_say_latched_when_the_status_shows_no_stop():
    url, firmware = sim_with(ForgetsItsStop)
    result = CliRunner().invoke(main, ["estop", "--port", url])
    assert result.exit_code == 1, result.output
    assert "NOT confirmed" in result.stderr and "latched" not in result.output
    ok_url, _ = sim_with(Firmware)
    fine = CliRunner().invoke(main, ["estop", "--port", ok_url])
    assert fine.exit_code == 0 and "emergency stop latched; state ESTOP" in fine.output

