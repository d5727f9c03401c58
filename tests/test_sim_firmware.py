"""The simulated firmware's state machine, driven with a made-up clock (no serial port here:
the driver tests talk to it through real pyserial)."""

import numpy as np
import pytest

from tenslab.drivers import protocol
from tenslab.drivers.codec import Frame, decode, encode, split
from tenslab.robots import load_robot
from tenslab.sim import Firmware, SimConfig
from tenslab.sim.firmware import FIRMWARE


class Bench:
    """A firmware and a host that sends frames at chosen times and decodes the answers."""

    def __init__(self, robot="six-rod", **options):
        self.fw = Firmware(load_robot(robot), SimConfig(**options), t=0.0)
        self.next_id = 0

    def send(self, t, verb, *args) -> Frame:
        """The reply to one request at time t (unsolicited frames go to self.unsolicited)."""
        self.next_id += 1
        frames = self._decode(self.fw.feed(encode(self.next_id, verb, *args), t))
        self.unsolicited = [f for f in frames if f.id == 0]
        (reply,) = [f for f in frames if f.id == self.next_id]
        return reply

    def ok(self, t, verb, *args) -> Frame:
        reply = self.send(t, verb, *args)
        assert reply.verb == "OK", reply
        return reply

    def advance(self, t) -> list[Frame]:
        return self._decode(self.fw.advance(t))

    def positions(self, t) -> np.ndarray:
        return np.array([int(v) for v in protocol.split_fields(self.ok(t, "POS").args)[0]])

    def status(self, t) -> dict:
        return protocol.split_fields(self.ok(t, "STAT").args)[1]

    @staticmethod
    def _decode(chunks) -> list[Frame]:
        return [decode(c.rstrip(b"\n")) for c in chunks]


def error_code(frame: Frame) -> int:
    assert frame.verb == "ER", frame
    return int(frame.args[0])


@pytest.fixture
def bench():
    b = Bench(position_noise=0.0, watchdog=100.0)  # exact positions; a watchdog that stays out of the way
    b.ok(0.0, "CLEAR")  # acknowledge the boot
    return b


@pytest.fixture
def watched():
    b = Bench(position_noise=0.0, watchdog=1.0)
    b.ok(0.0, "CLEAR")
    return b


def test_boots_latched_reset_and_refuses_motion_until_cleared():
    b = Bench()
    assert b.status(0.0)["latch"] == "RESET"
    assert error_code(b.send(0.0, "SET", 0, 250000)) == protocol.Err.RESET
    b.ok(0.0, "CLEAR")
    assert b.status(0.0)["st"] == "READY"
    b.ok(0.0, "SET", 0, 250000)


def test_actuators_move_at_their_speed_and_readings_mid_move_show_it(bench):
    # 0.02 m/s = 20000 um/s: 300000 -> 200000 takes 5 s
    bench.ok(1.0, "SET", 0, 200000)
    assert bench.positions(2.0)[0] == 280000
    assert bench.status(2.0)["mv"] == "1" and bench.status(2.0)["st"] == "MOVING"
    assert bench.positions(3.5)[0] == 250000
    assert bench.positions(6.5)[0] == 200000
    assert bench.status(6.5)["mv"] == "0"
    assert np.all(bench.positions(6.5)[1:] == 300000)  # the others never moved


def test_a_new_target_mid_move_starts_from_where_the_actuator_is(bench):
    bench.ok(1.0, "SET", 0, 200000)
    bench.ok(2.0, "SET", 0, 300000)  # at 280000 now: back up
    assert bench.positions(2.5)[0] == 290000


def test_setall_is_all_or_nothing_and_out_of_range_is_refused(bench):
    values = [250000] * 24
    values[7] = 300001
    reply = bench.send(1.0, "SETALL", *values)
    assert error_code(reply) == protocol.Err.RANGE and "ch=7" in reply.args
    assert bench.status(1.0)["mv"] == "0"  # nothing moves
    assert error_code(bench.send(1.0, "SET", 3, 199999)) == protocol.Err.RANGE
    assert bench.fw.stats.range_refused == 2
    bench.ok(1.0, "SETALL", *[250000] * 24)
    assert bench.status(1.1)["mv"] == f"{(1 << 24) - 1:x}"


@pytest.mark.parametrize("verb, args, code", [
    ("SET", (0,), protocol.Err.SYNTAX), ("SET", (0, "2.5e5"), protocol.Err.SYNTAX),
    ("SET", (24, 250000), protocol.Err.CHANNEL), ("SETALL", (250000,) * 23, protocol.Err.SYNTAX),
    ("JUMP", (), protocol.Err.UNKNOWN), ("CHAN", (-1,), protocol.Err.CHANNEL), ("TELEM", (5,), protocol.Err.RANGE),
])
def test_malformed_requests_get_their_error_code(bench, verb, args, code):
    assert error_code(bench.send(1.0, verb, *args)) == code


def test_damaged_frames_are_reported_with_id_0_and_counted(bench):
    frame = bytearray(encode(5, "SET", 0, 250000))
    frame[4] ^= 0x01
    out = [decode(c.rstrip(b"\n")) for c in bench.fw.feed(bytes(frame), 1.0)]
    assert out == [Frame(0, "ER", ("1", "BADFRAME", "crc"))]
    assert bench.status(1.0)["bad"] == "1" and bench.status(1.0)["mv"] == "0"


def test_watchdog_holds_within_its_time_when_the_host_goes_silent(watched):
    bench = watched
    bench.ok(0.5, "SET", 0, 200000)  # the last frame: the watchdog (1 s) trips at t = 1.5
    assert bench.advance(1.499) == []
    (event,) = bench.advance(2.5)
    fields = protocol.split_fields(event.args)[1]
    assert event.args[0] == "WDOG" and fields["quiet"] == "1000" and fields["t"] == "1500"
    assert bench.positions(3.0)[0] == 280000  # stopped where it was at t = 1.5, not at 2.5
    assert bench.status(3.0)["latch"] == "WDOG"
    assert error_code(bench.send(3.0, "SET", 0, 250000)) == protocol.Err.WDOG
    bench.ok(3.0, "CLEAR")
    bench.ok(3.0, "SET", 0, 250000)


def test_any_valid_frame_feeds_the_watchdog(watched):
    bench = watched
    for t in np.arange(0.5, 5.0, 0.5):
        bench.ok(float(t), "PING")
    assert "WDOG" not in bench.status(5.0)["latch"]


def test_the_watchdog_is_not_armed_before_the_first_frame():
    b = Bench()
    assert b.advance(100.0) == []


def test_watchdog_release_lets_the_spools_pay_out():
    b = Bench("twelve-rod", watchdog_action="release", position_noise=0.0)
    b.ok(0.0, "CLEAR")
    (event,) = b.advance(1.5)
    assert "action=release" in event.args
    hi = b.fw.channels[0].hi
    assert np.all(b.positions(100.0) == hi)


def test_emergency_stop_latches_until_cleared_and_refuses_motion(bench):
    bench.ok(1.0, "SETALL", *[200000] * 24)
    bench.ok(2.0, "ESTOP")
    frozen = bench.positions(2.0)
    assert np.all(frozen == 280000)
    for t in (3.0, 4.0):
        assert error_code(bench.send(t, "SET", 0, 250000)) == protocol.Err.ESTOP
        assert error_code(bench.send(t, "SETALL", *[250000] * 24)) == protocol.Err.ESTOP
        bench.ok(t, "PING")  # everything else works
        assert np.array_equal(bench.positions(t), frozen)
        assert bench.status(t)["st"] == "ESTOP"
    bench.ok(5.0, "CLEAR")
    bench.ok(5.0, "SET", 0, 250000)


def test_emergency_stop_survives_a_firmware_reset(bench):
    bench.ok(1.0, "ESTOP")
    out = [decode(c.rstrip(b"\n")) for c in bench.fw.reset(1.5)]
    assert out == [Frame(0, "EV", ("BOOT", "boot=2", f"fw={FIRMWARE}"))]
    assert bench.status(1.6)["latch"] == "ESTOP,RESET"


def test_a_reset_keeps_the_actuators_where_they_are_and_latches_reset(bench):
    bench.ok(1.0, "SET", 0, 200000)
    bench.fw.reset(2.0)
    assert bench.positions(5.0)[0] == 280000
    assert bench.status(5.0)["boot"] == "2" and bench.status(5.0)["latch"] == "RESET"


def test_a_jammed_channel_latches_fault_after_the_stall_time(bench):
    bench.fw.jam(2, 0.5)
    bench.ok(1.0, "SET", 2, 250000)
    assert bench.advance(1.19) == []
    (event,) = bench.advance(1.5)
    assert event.args[:3] == ("STALL", "t=1200", "ch=2")
    status = bench.status(1.5)
    assert status["latch"] == "FAULT" and status["flt"] == "4"
    assert error_code(bench.send(1.5, "SET", 0, 250000)) == protocol.Err.FAULT
    bench.ok(1.6, "CLEAR")
    assert bench.status(1.6)["flt"] == "0"
    bench.ok(1.6, "SET", 2, 250000)  # still jammed: it stalls again
    assert bench.advance(2.0)[0].args[:3] == ("STALL", "t=1800", "ch=2")


def test_a_channel_jammed_mid_move_stops_there(bench):
    bench.ok(1.0, "SET", 0, 200000)
    bench.fw.jam(0, 2.0)
    assert bench.positions(2.1)[0] == 280000
    assert bench.status(2.3)["flt"] == "1"


def test_telemetry_every_period_and_no_backlog_when_late(bench):
    bench.ok(1.0, "TELEM", 100)
    frames = [f for t in (1.05, 1.15, 1.25, 1.35) for f in bench.advance(t)]
    assert [f.verb for f in frames] == ["TEL"] * 3
    assert [f.args[0] for f in frames] == ["t=1100", "t=1200", "t=1300"]
    assert len(frames[0].args) == 3 + 24
    late = bench.advance(9.0)  # called late: one frame, the latest due
    assert [f.args[0] for f in late] == ["t=9000"]
    bench.ok(9.0, "TELEM", 0)
    assert bench.advance(12.0) == []


def test_length_readings_follow_the_actuation(bench):
    def lengths(t):
        return np.array([int(v) for v in protocol.split_fields(bench.ok(t, "LEN").args)[0]]) * 1e-6

    before = lengths(1.0)
    bench.ok(1.0, "SET", 0, 200000)
    after = lengths(10.0)
    assert after[0] < before[0] - 0.05  # the 10 cm shorter actuator pulls its edge in (noise is 1 mm)


def test_no_length_sensors_read_as_dashes():
    b = Bench(sensors="none")
    values = protocol.split_fields(b.ok(0.0, "LEN").args)[0]
    assert values == [protocol.NO_VALUE] * 24
    assert "len=0" in b.ok(0.0, "CHAN", 0).args


def test_firmware_output_is_always_valid_frames(bench):
    out = b"".join(bench.fw.feed(b"\xff\x00$$$garbage\n$1 SET*0000\n" + encode(9, "STAT"), 1.0))
    items, tail, _ = split(out)
    assert tail == b"" and all(isinstance(i, Frame) for i in items)


def test_estop_with_extra_words_still_stops_and_says_they_were_ignored(bench):
    """Issue 10 item 13 made extra arguments a SYNTAX error; a stop is the exception."""
    assert error_code(bench.send(1.0, "PING", "now")) == protocol.Err.SYNTAX
    bench.ok(1.0, "SETALL", *[200000] * 24)
    reply = bench.ok(2.0, "ESTOP", "now", "please")
    assert reply.args == ("ignored=2",)
    frozen = bench.positions(2.0)
    assert np.all(frozen == 280000)
    assert error_code(bench.send(3.0, "SET", 0, 250000)) == protocol.Err.ESTOP
    assert np.array_equal(bench.positions(3.0), frozen)
    assert bench.status(3.0)["latch"] == "ESTOP" and bench.status(3.0)["estops"] == "1"
