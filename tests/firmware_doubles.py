"""Firmware doubles: the Python simulated firmware with one rule of docs/protocol.md broken each,
for the conformance suite to catch (tests/test_firmware_check.py). Each names the clause (the
section of docs/protocol.md) whose check must fail. Served through real pyserial: `serve(Double)`
puts one in a SimRobot behind a SimServer (socket://127.0.0.1:PORT)."""

import contextlib
import re

from tenslab.drivers import protocol
from tenslab.drivers.codec import Frame, crc16
from tenslab.sim import SimConfig, SimRobot
from tenslab.sim.firmware import Firmware
from tenslab.sim.server import SimServer

WATCHDOG_S = 0.5  # short, so each double's run of the suite is quick (not so short that a loaded machine trips it)


class WrongReplyCrc(Firmware):
    clause = "Handshake"  # nothing it says can be read: the handshake fails and the suite stops there

    def feed(self, data, t, session=None):
        return [frame[:-3] + (b"00\n" if frame[-3:-1] != b"00" else b"11\n") for frame in super().feed(data, t, session)]


class NoReplyCache(Firmware):
    clause = "Reply cache"  # a retried ESTOP is counted twice

    @staticmethod
    def _remember(session, key, verb, reply):
        pass


class ClearIgnoresCount(Firmware):
    clause = "Latches, emergency stop, CLEAR"  # the conditional CLEAR never says STALE

    def _clear(self, args, t):
        if len(args) == 2 and args[1].isdigit():
            args = [args[0], str(self.stats.estops)]
        return super()._clear(args, t)


class LateWatchdog(Firmware):
    clause = "Heartbeat and watchdog"  # says wd=500 but trips after 750 ms

    def __init__(self, robot, config, t=0.0, **kw):
        super().__init__(robot, config.__class__(**{**config.__dict__, "watchdog": config.watchdog * 1.5}), t, **kw)

    def _hello(self, args, t):
        return [f"wd={round(WATCHDOG_S * 1000)}" if a.startswith("wd=") else a for a in super()._hello(args, t)]


class NeverTrips(LateWatchdog):
    clause = "Heartbeat and watchdog"

    def __init__(self, robot, config, t=0.0, **kw):
        Firmware.__init__(self, robot, config.__class__(**{**config.__dict__, "watchdog": 1e6}), t, **kw)


class EstopNeedsChecksum(Firmware):
    clause = "Typing by hand"  # `$1 ESTOP` typed at a terminal is refused

    def _receive(self, item, t, session):
        if isinstance(item, Frame) and not item.checked:
            return self._bad("no-checksum", t)
        return super()._receive(item, t, session)


class AcceptsOutOfRange(Firmware):
    clause = "Motion: SET, SETALL, HOLD"  # SET beyond max is carried out

    def _check_range(self, i, value):
        pass


class NoBadframeReport(Firmware):
    clause = "Frames"  # rejects damaged frames silently

    def _bad(self, reason, t):
        self.stats.bad_frames += 1
        return []


class AcceptsLongLines(Firmware):
    clause = "Frames"  # a 1024-byte line buffer: takes a 513-byte frame

    _LONG = re.compile(rb"\$([^*\r\n]+)\*([0-9A-Fa-f]{4})[\r\n]+\Z")

    def feed(self, data, t, session=None):
        match = self._LONG.match(data)
        if match and protocol.MAX_FRAME < len(data) <= 1024 and int(match[2], 16) == crc16(match[1]):
            words = match[1].decode("ascii").split(" ")
            out = self.advance(t)
            return out + self._receive(Frame(int(words[0]), words[1], tuple(words[2:])), t, session or self.session)
        return super().feed(data, t, session)


class FloodsReports(Firmware):
    clause = "Frames"  # no rate limit: every rejected frame answered

    def _bad(self, reason, t):
        self._bad_tokens = float(protocol.BAD_FRAME_REPLIES_PER_S)  # the bucket never runs dry
        return super()._bad(reason, t)


class ByeKeepsWatchdog(Firmware):
    clause = "Heartbeat and watchdog"  # BYE answers OK and disarms nothing

    def _bye(self, args, t):
        return []


class PingTakesArguments(Firmware):
    clause = "Commands"  # `PING now` is OK instead of 2 SYNTAX

    def _ping(self, args, t):
        return []


class DropsRepeatedReads(Firmware):
    clause = "Requests and replies"  # a read repeated with its id is taken for a duplicate and not answered

    def _receive(self, item, t, session):
        if isinstance(item, Frame) and item.verb in ("STAT", "POS", "LEN", "CUR"):
            seen = (item.id, str(item))
            if getattr(self, "_last_read", None) == seen:
                return []
            self._last_read = seen
        return super()._receive(item, t, session)


class PosMissesAChannel(Firmware):
    clause = "Readings: POS, LEN, CUR"  # POS leaves the last channel out

    def _pos(self, args, t):
        return super()._pos(args, t)[:-1]


class StatWithoutEstops(Firmware):
    clause = "Status: STAT"  # STAT lacks the estops= count (revision 2 needs it for the conditional CLEAR)

    def _stat(self, args, t):
        return [f for f in super()._stat(args, t) if not f.startswith("estops=")]


class TelemetryNeverStops(Firmware):
    clause = "Unsolicited frames (id 0)"  # TELEM 0 answers OK and telemetry goes on

    def _telem(self, args, t):
        if tuple(args) == ("0",) and self.telemetry_period:
            return []
        return super()._telem(args, t)


DOUBLES = [WrongReplyCrc, NoReplyCache, ClearIgnoresCount, LateWatchdog, NeverTrips, EstopNeedsChecksum,
           AcceptsOutOfRange, NoBadframeReport, AcceptsLongLines, FloodsReports, ByeKeepsWatchdog, PingTakesArguments,
           DropsRepeatedReads, PosMissesAChannel, StatWithoutEstops, TelemetryNeverStops]


@contextlib.contextmanager
def serve(firmware_class, robot, **options):
    """A SimRobot running `firmware_class` on loopback TCP; yields (its socket:// URL, the SimRobot)."""
    config = SimConfig(watchdog=WATCHDOG_S, speed=0.05, **options)
    sim = SimRobot(robot, config)
    sim.firmware = firmware_class(robot, config, sim.firmware_time())
    with SimServer(sim) as server:
        yield server.url, sim


class StopPressedDuringCheck(Firmware):
    """Not a broken rule: a person presses the stop button while the suite runs (just before the
    suite's second conditional CLEAR arrives). The suite must leave that stop latched."""

    def _clear(self, args, t):
        valid = len(args) == 2 and args[0] == "ESTOP" and args[1].isdigit() and int(args[1]) <= protocol.MAX_COUNT
        self.clears = getattr(self, "clears", 0) + valid
        if valid and self.clears == 2:
            self._estop([], t)  # the button: latched and counted
        return super()._clear(args, t)
