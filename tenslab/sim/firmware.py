"""The simulated firmware: wire protocol v1 (docs/protocol.md) in front of the robot's `Plant`
(sim/plant.py: the twin, its hidden parameters and sensors, shared with the native firmwares).

A state machine with an explicit clock: every call passes the time `t` (seconds, any
origin), so tests can drive it with made-up times and transports with time.monotonic().
`feed(data, t)` takes bytes from the host and returns the frames to send back;
`advance(t)` returns what the firmware sends on its own (telemetry, events) up to t.
Timed behaviour (watchdog, stall detection, telemetry) happens at its exact time, however
seldom the firmware is called.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import re

import numpy as np

from .. import __version__
from ..drivers import protocol
from ..drivers.codec import BadFrame, Decoder, crc16, encode
from ..drivers.edges import NOMINAL_COUNTS_PER_REV, NOMINAL_SPOOL_RADIUS_M, ChannelInfo
from ..drivers.protocol import Err
from ..errors import TenslabError
from .config import SimConfig
from .motion import Motion
from .plant import Plant

FIRMWARE = f"tenslab-sim/{__version__}"
_INTEGER = re.compile(r"-?[0-9]{1,9}\Z")


class _Refused(Exception):
    def __init__(self, code: Err, *detail):
        super().__init__(code.name)
        self.code, self.detail = code, [str(d) for d in detail]


class Session:
    """One host connection's end of the line: its own decoder (frames of two hosts never mix),
    whether it owns motion, the line a person is typing in lenient mode, and the reply cache
    (revision 2: a retried command is answered again, not carried out twice)."""

    def __init__(self, *, observer: bool = False):
        self.decoder = Decoder(allow_unchecked=True)
        self.observer = observer
        self.typed = bytearray()
        self.replies: collections.OrderedDict = collections.OrderedDict()  # (id, body CRC) -> reply bytes


@dataclasses.dataclass
class FirmwareStats:
    frames: int = 0  # valid frames received
    bad_frames: int = 0  # rejected frames (checksum, framing, no checksum)
    garbage_bytes: int = 0
    range_refused: int = 0  # motion commands refused because a value was out of range
    motion_commands: int = 0  # SET / SETALL accepted
    boots: int = 0
    estops: int = 0  # ESTOP requests accepted (also in STAT: a host tells its own stop from a person's)
    internal_errors: int = 0  # handlers that failed (answered 10 INTERNAL)
    bad_replies_suppressed: int = 0  # BADFRAME reports left out by the rate limit


def channel_table(robot, config: SimConfig) -> list[ChannelInfo]:
    """The firmware's channels: one per edge, in the robot file's edge order."""
    sensor = config.sensors == "all"
    channels = []
    for e in range(robot.n_edges):
        lo_m, hi_m = float(robot.d_min[e]), float(robot.d_max[e])
        if robot.edge_kind == "linear-actuator":
            info = ChannelInfo(e, "lin", round(lo_m * 1e6), round(hi_m * 1e6), round(config.speed * 1e6),
                               robot.edge_name(e), sensor)
        else:
            per_count = 2 * math.pi * NOMINAL_SPOOL_RADIUS_M / NOMINAL_COUNTS_PER_REV
            info = ChannelInfo(e, "spool", 0, round((hi_m - lo_m) / per_count), max(1, round(config.speed / per_count)),
                               robot.edge_name(e), sensor, NOMINAL_COUNTS_PER_REV, NOMINAL_SPOOL_RADIUS_M, lo_m)
        channels.append(info)
    return channels


class Firmware:
    """One simulated robot's firmware and physics. Not thread-safe: callers serialise."""

    def __init__(self, robot, config: SimConfig = SimConfig(), t: float = 0.0, *, boot: int = 0):
        """boot: the boot counter before this power-on (a server keeps it across restarts)."""
        if robot.n_edges > protocol.MAX_CHANNELS:
            raise TenslabError(f"robot {robot.name!r} has {robot.n_edges} edges; protocol v1 carries {protocol.MAX_CHANNELS}")
        self.robot, self.config = robot, config
        self.channels = channel_table(robot, config)
        # the physical side (twin, hidden parameters, sensors), powered on at its neutral shape
        self.plant = Plant(robot, config, self.channels, t)
        self.hidden, self.twin, self.rng = self.plant.hidden, self.plant.twin, self.plant.rng
        self.serial = f"SIM-{robot.name}-{config.seed:04d}"
        self.stats = FirmwareStats()
        self.motion = Motion(self.plant.neutral, [ch.speed for ch in self.channels], t)
        self._lo = np.array([ch.lo for ch in self.channels])
        self._hi = np.array([ch.hi for ch in self.channels])
        self.motion_log = collections.deque(maxlen=10_000)  # (t, targets) of every accepted SET / SETALL
        self.boot = int(boot)
        self.latches: set[str] = set()
        self.faults = np.zeros(robot.n_edges, bool)  # channels whose stall latched FAULT
        self._handlers = {"HELLO": self._hello, "CHAN": self._chan, "SET": self._set, "SETALL": self._setall,
                          "HOLD": self._hold, "POS": self._pos, "LEN": self._len, "CUR": self._cur, "IMU": self._imu,
                          "STAT": self._stat, "PING": self._ping, "ESTOP": self._estop, "CLEAR": self._clear,
                          "TELEM": self._telem, "BYE": self._bye}
        if not config.imu:  # a firmware without an IMU does not know the verb
            del self._handlers["IMU"]
        self.session = Session()  # the motion owner's (the only one on a serial line)
        self._bad_tokens, self._bad_at, self._suppressed = float(protocol.BAD_FRAME_REPLIES_PER_S), t, 0
        self._power_on(t)

    # -- life cycle --------------------------------------------------------------------
    def _power_on(self, t: float) -> list[bytes]:
        """Boot: motion stopped, RESET latched (ESTOP survives a reset: it is a hardware latch)."""
        self.boot += 1
        self.stats.boots += 1
        self.boot_time = t
        self.latches = {"RESET"} | (self.latches & {"ESTOP"})
        self.faults[:] = False
        self.session = Session()
        self.motion.hold(t)
        self.last_rx = -math.inf  # the watchdog is armed by the first valid frame after boot
        self.telemetry_period = 0.0
        self.next_telemetry = math.inf
        return [encode(0, "EV", "BOOT", f"boot={self.boot}", f"fw={FIRMWARE}")]

    def reset(self, t: float) -> list[bytes]:
        """A firmware reset (brown-out, crash): state is lost, the actuators stay where they are."""
        out = self.advance(t)
        return out + self._power_on(t)

    def jam(self, channel: int, t: float, jammed: bool = True) -> list[bytes]:
        """Jam (or free) a channel's motor: an injected stall."""
        out = self.advance(t)
        self.plant.jam(channel, jammed)
        self.motion.jam(channel, t, jammed)  # the simulated motor makes no progress while jammed
        return out

    def ms(self, t: float) -> int:
        return int(round((t - self.boot_time) * 1000))

    # -- input -------------------------------------------------------------------------
    def feed(self, data: bytes, t: float, session: Session | None = None) -> list[bytes]:
        """Bytes from a host (the motion owner's session unless another is given); the replies."""
        session = self.session if session is None else session
        out = self.advance(t)
        if self.config.lenient:
            data = _edited(session.typed, data)
        decoder = session.decoder
        before = decoder.garbage_bytes
        for item in decoder.feed(data):
            out += self._receive(item, t, session)
        self.stats.garbage_bytes += decoder.garbage_bytes - before
        return out

    def _receive(self, item, t: float, session: Session) -> list[bytes]:
        if isinstance(item, BadFrame):
            return self._bad(item.reason, t)
        if not item.checked and not (self.config.lenient or item.verb == "ESTOP"):
            return self._bad("no-checksum", t)  # only ESTOP works without a checksum
        self.stats.frames += 1
        if not session.observer:
            self.last_rx = t  # only the host that owns motion feeds the watchdog
        if item.id == protocol.UNSOLICITED_ID:
            return [encode(0, "ER", int(Err.SYNTAX), Err.SYNTAX.name, "id-0-is-the-firmware's")]
        key = _cache_key(item)
        if key in session.replies:
            return [self._replay(item, t, session.replies[key])]
        reply = self._answer(item, t, session)
        if item.verb in ("HELLO", "BYE"):
            # a host's session starts or ends: ids start again with the next one, so a SET of
            # the next session must never be taken for a twin of this one's (one serial line)
            session.replies.clear()
        elif key is not None:
            self._remember(session, key, item.verb, reply)
        return [reply]

    def _replay(self, item, t: float, reply: bytes) -> bytes:
        """A repeated copy (same id, same body CRC) of a cached command: its reply again, nothing
        carried out again, except that a repeated ESTOP still stops and latches (not counted)."""
        if item.verb == "ESTOP":
            self.latches.add("ESTOP")
            self.motion.hold(t)
        return reply

    @staticmethod
    def _remember(session: Session, key, verb: str, reply: bytes) -> None:
        """Keep the reply of a state-changing command; a successful CLEAR starts the cache afresh
        (then holds only itself), so no reply from before a clear is ever replayed after it."""
        if verb == "CLEAR" and reply.split(b" ", 2)[1][:2] == b"OK":
            session.replies.clear()
        session.replies[key] = reply
        while len(session.replies) > protocol.REPLY_CACHE:
            session.replies.popitem(last=False)

    def _answer(self, item, t: float, session: Session) -> bytes:
        handler = self._handlers.get(item.verb)
        try:
            if handler is None:
                raise _Refused(Err.UNKNOWN, item.verb)
            if session.observer and item.verb not in protocol.OBSERVER:
                raise _Refused(Err.BUSY, "another-connection-owns-motion", "allowed:" + ",".join(sorted(protocol.OBSERVER)))
            if session.observer and item.verb == "BYE":
                return encode(item.id, "OK")  # an observer leaving: the owner's watchdog stays armed
            return encode(item.id, "OK", *handler(list(item.args), t))
        except _Refused as refusal:
            return encode(item.id, "ER", int(refusal.code), refusal.code.name, *refusal.detail)
        except Exception as exc:  # noqa: BLE001 (a firmware bug answers INTERNAL; the robot keeps serving)
            self.stats.internal_errors += 1
            return encode(item.id, "ER", int(Err.INTERNAL), Err.INTERNAL.name, type(exc).__name__)

    def _bad(self, reason: str, t: float) -> list[bytes]:
        """Report a rejected frame, at most BAD_FRAME_REPLIES_PER_S a second (a token bucket):
        a flood of junk is answered by a trickle, the first report after a gap says how many
        were left out."""
        self.stats.bad_frames += 1
        rate = protocol.BAD_FRAME_REPLIES_PER_S
        self._bad_tokens = min(rate, self._bad_tokens + (t - self._bad_at) * rate)
        self._bad_at = t
        if self._bad_tokens < 1:
            self.stats.bad_replies_suppressed += 1
            self._suppressed += 1
            return []
        self._bad_tokens -= 1
        suppressed, self._suppressed = self._suppressed, 0
        return [encode(0, "ER", int(Err.BADFRAME), Err.BADFRAME.name, reason,
                       *([f"suppressed={suppressed}"] if suppressed else []))]

    # -- timed behaviour ---------------------------------------------------------------
    def advance(self, t: float) -> list[bytes]:
        """Run the watchdog, stall detection and telemetry up to time t; their frames."""
        self.plant.advance(t, self.motion.positions)  # the plant moves on its own (dynamics) up to now
        out = []
        while True:
            armed = math.isfinite(self.last_rx) and "WDOG" not in self.latches
            watchdog = self.last_rx + self.config.watchdog if armed else math.inf
            stall = self.motion.stall_detected_at(self.config.stall_time)
            due = min(watchdog, stall, self.next_telemetry)
            if due > t:
                return out
            if due == watchdog:
                out += self._watchdog_trip(due)
            elif due == stall:
                out += self._stall(due)
            else:
                out += self._telemetry(due, t)

    def _watchdog_trip(self, t: float) -> list[bytes]:
        self.latches.add("WDOG")
        self.motion.hold(t)
        if self.config.watchdog_action == "release" and self.robot.edge_kind == "spool":
            self.motion.set_targets(t, self._hi)  # unpowered spools pay their strings out
        return [encode(0, "EV", "WDOG", f"t={self.ms(t)}", f"quiet={round((t - self.last_rx) * 1000)}",
                       f"action={self.config.watchdog_action}")]

    def _stall(self, t: float) -> list[bytes]:
        jammed = self.motion.jammed(t)
        self.faults |= jammed
        self.latches.add("FAULT")
        self.motion.hold(t)
        return [encode(0, "EV", "STALL", f"t={self.ms(t)}", f"ch={int(np.flatnonzero(jammed)[0])}",
                       f"flt={protocol.mask_to_hex(self.faults)}")]

    def _telemetry(self, due: float, t: float) -> list[bytes]:
        behind = math.floor((t - due) / self.telemetry_period + 1e-9)  # a late firmware sends one, not a backlog
        self.next_telemetry = due + (behind + 1) * self.telemetry_period
        now = due + behind * self.telemetry_period
        return [encode(0, "TEL", f"t={self.ms(now)}", f"st={self._state(now)}",
                       f"mv={protocol.mask_to_hex(self.motion.driven(now))}", *self._positions(now))]

    # -- state -------------------------------------------------------------------------
    def _state(self, t: float) -> str:
        for latch in protocol.LATCHES:
            if latch in self.latches:
                return latch
        return "MOVING" if self.motion.driven(t).any() else "READY"

    def _refuse_if_latched(self) -> None:
        for latch, code in protocol.LATCHES.items():
            if latch in self.latches:
                raise _Refused(code, "CLEAR-first")

    def true_d(self, t: float) -> np.ndarray:
        """The actuators' true lengths now, m (what the twin relaxes with)."""
        return self.plant.true_d(self.motion.positions(t))

    def _positions(self, t: float) -> list[str]:
        units = self.motion.positions(t)
        if self.robot.edge_kind == "linear-actuator" and self.config.position_noise:
            units = units + self.rng.normal(0.0, self.config.position_noise * 1e6, units.shape)
        return [str(int(round(u))) for u in np.clip(units, self._lo, self._hi)]

    # -- commands (each returns the OK reply's arguments or raises _Refused) -------------
    def _hello(self, args, t):
        _count(args, 0)
        return [f"proto={protocol.PROTOCOL_VERSION}", f"rev={protocol.REVISION}", f"robot={self.robot.name}",
                f"ch={len(self.channels)}",
                f"fw={FIRMWARE}", f"sn={self.serial}", f"boot={self.boot}",
                f"wd={round(self.config.watchdog * 1000)}", f"wdmode={self.config.watchdog_action}",
                f"maxlen={protocol.MAX_FRAME}", *(["imu=1"] if self.config.imu else []), *self._timescale_field()]

    def _timescale_field(self) -> list[str]:
        """``ts=`` (simulated robots only, and only when not 1): how many times the wall clock
        this firmware's clock runs, so a host can pace its heartbeat and ramps."""
        return [] if self.config.timescale == 1 else [f"ts={self.config.timescale:g}"]

    def _chan(self, args, t):
        _count(args, 1)
        return self.channels[self._channel(args[0])].to_fields()

    def _channel(self, text: str) -> int:
        i = _int(text)
        if not 0 <= i < len(self.channels):
            raise _Refused(Err.CHANNEL, f"ch={i}", f"channels=0..{len(self.channels) - 1}")
        return i

    def _set(self, args, t):
        _count(args, 2)
        self._refuse_if_latched()
        i, value = self._channel(args[0]), _int(args[1])
        self._check_range(i, value)
        targets = self.motion.target.copy()
        targets[i] = value
        self._move(t, targets)
        return []

    def _setall(self, args, t):
        _count(args, len(self.channels))
        self._refuse_if_latched()
        values = [_int(a) for a in args]
        for i, value in enumerate(values):
            self._check_range(i, value)
        self._move(t, values)
        return []

    def _check_range(self, i: int, value: int) -> None:
        if not self._lo[i] <= value <= self._hi[i]:
            self.stats.range_refused += 1
            raise _Refused(Err.RANGE, f"ch={i}", f"value={value}", f"min={self._lo[i]}", f"max={self._hi[i]}")

    def _move(self, t, targets) -> None:
        self.stats.motion_commands += 1
        self.motion_log.append((t, np.array(targets, dtype=int)))
        self.motion.set_targets(t, targets)

    def _hold(self, args, t):
        _count(args, 0)
        self.motion.hold(t)
        return []

    def _pos(self, args, t):
        _count(args, 0)
        return [f"t={self.ms(t)}", *self._positions(t)]

    def _len(self, args, t):
        _count(args, 0)
        return [f"t={self.ms(t)}", *self.plant.lengths(self.motion.positions(t))]

    def _cur(self, args, t):
        _count(args, 0)
        currents = self.plant.currents(self.motion.positions(t), self.motion.driven(t), self.motion.jammed(t))
        return [f"t={self.ms(t)}", *map(str, currents)]

    def _imu(self, args, t):
        _count(args, 0)
        return [f"t={self.ms(t)}", *map(str, self.plant.imu(self.motion.positions(t)))]

    def _latched(self) -> str:
        return ",".join(latch for latch in protocol.LATCHES if latch in self.latches) or protocol.NO_VALUE

    def _stat(self, args, t):
        _count(args, 0)
        return [f"t={self.ms(t)}", f"st={self._state(t)}", f"latch={self._latched()}",
                f"mv={protocol.mask_to_hex(self.motion.driven(t))}", f"flt={protocol.mask_to_hex(self.faults)}",
                f"boot={self.boot}", f"bad={self.stats.bad_frames}", f"estops={self.stats.estops}",
                *self._ground_field()]

    def _ground_field(self) -> list[str]:
        """``gnd=`` (the plant twin only): the nodes touching the floor, a hex mask (node i = bit i,
        the robot file's node order): ground-contact sensors on the rod ends. ``gndh=n:m1,m2,..``:
        the last stances counted (oldest first), the newest being number n since power-on."""
        ground = self.plant.ground()
        return [] if ground is None else [f"gnd={ground[0]}", f"gndh={ground[1]}"]

    def _ping(self, args, t):
        _count(args, 0)
        return []

    def _estop(self, args, t):
        """Stop and latch ESTOP. Extra words (a person typing `$1 ESTOP now`) still stop the
        robot: a stop is never refused for its syntax; the reply says how many were ignored."""
        self.latches.add("ESTOP")
        self.motion.hold(t)
        self.stats.estops += 1
        return [f"ignored={len(args)}"] if args else []

    def _bye(self, args, t):
        """A host ends its session cleanly: the watchdog disarms until the next valid frame, so
        the silence after a clean close latches nothing (a host that vanishes sends no BYE)."""
        _count(args, 0)
        self.last_rx = -math.inf
        return []

    def _clear(self, args, t):
        """`CLEAR`: every latch (a person's decision). `CLEAR <latches> <estops>` (revision 2):
        a compare-and-clear, atomic here, so a stop that came after the host read STAT (the
        count moved) is never cleared by a host acting on what it read."""
        if not args:
            self.latches.clear()
            self.faults[:] = False
            return []
        if len(args) != 2:
            raise _Refused(Err.SYNTAX, "expected-0-or-2-arguments", f"got-{len(args)}")
        names, seen = _latch_names(args[0]), _counter(args[1])
        if seen != self.stats.estops:
            raise _Refused(Err.STALE, f"estops={self.stats.estops}", f"latch={self._latched()}")
        self.latches -= names
        if "FAULT" in names:
            self.faults[:] = False
        return [f"latch={self._latched()}"]

    def _telem(self, args, t):
        _count(args, 1)
        period_ms = _int(args[0])
        if period_ms and not protocol.TELEMETRY_MIN_MS <= period_ms <= protocol.TELEMETRY_MAX_MS:
            raise _Refused(Err.RANGE, f"value={period_ms}", f"min={protocol.TELEMETRY_MIN_MS}",
                           f"max={protocol.TELEMETRY_MAX_MS}")
        self.telemetry_period = period_ms / 1000.0
        self.next_telemetry = t + self.telemetry_period if period_ms else math.inf
        return []


_ERASE = (0x08, 0x7F)  # backspace and delete, as terminals send them
_LINE_END = (0x0A, 0x0D)


def _edited(typed: bytearray, data: bytes) -> bytes:
    """Lenient mode takes a line as a person edited it: a backspace removes the byte before it.
    `typed` holds the unfinished line between calls; complete lines are returned."""
    out = bytearray()
    for byte in data:
        if byte in _ERASE:
            if typed:
                typed.pop()
        elif byte in _LINE_END:
            out += typed
            out.append(byte)
            typed.clear()
        else:
            typed.append(byte)
    if len(typed) > 4 * protocol.MAX_FRAME:  # a line that never ends goes to the decoder (too long)
        out += typed
        typed.clear()
    return bytes(out)


def _cache_key(item):
    """(id, body CRC) of a checked state-changing frame, the reply cache's key; None for reads
    and for frames typed without a checksum (a person's `$1 ESTOP` twice is two stops)."""
    if not item.checked or item.verb not in protocol.CHANGES_STATE:
        return None
    return item.id, crc16(str(item).encode("ascii"))


def _latch_names(text: str) -> set[str]:
    names = text.split(",")
    if not all(name in protocol.LATCHES for name in names):
        raise _Refused(Err.SYNTAX, f"not-latches:{text[:32]}", "allowed:" + ",".join(protocol.LATCHES))
    return set(names)


def _counter(text: str) -> int:
    if not (text.isascii() and text.isdigit() and len(text) <= 10 and int(text) <= protocol.MAX_COUNT):
        raise _Refused(Err.SYNTAX, f"not-a-count:{text[:16]}", f"allowed:0..{protocol.MAX_COUNT}")
    return int(text)


def _count(args, n: int) -> None:
    if len(args) != n:
        raise _Refused(Err.SYNTAX, f"expected-{n}-arguments", f"got-{len(args)}")


def _int(text: str) -> int:
    if not _INTEGER.match(text):
        raise _Refused(Err.SYNTAX, f"not-an-integer:{text[:16]}")
    return int(text)
