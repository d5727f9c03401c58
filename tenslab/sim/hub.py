"""A simulated robot on the end of a cable: the firmware, and the wire with its faults.

Transports (the in-process ``sim://`` port, the TCP server, the pty) talk to a `SimRobot`
through one connection at a time: `connect()`, `write()`, `read()`, `close()`. The wire
between host and firmware injects the faults of `Faults` (corrupted bytes, lost frames,
late replies) and the ones a test triggers: `unplug()` (a disconnect), `reset_firmware()`,
`jam()` (a stalled channel). The firmware keeps running while no host is connected.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import re
import threading
import time

import numpy as np

from .config import SimConfig
from .firmware import Firmware, Session

_TICK = 0.005  # s: a waiting reader wakes this often to let timed firmware events out
_MAX_LINE = 2048  # a line that never ends is handed over anyway (the firmware discards it)
_EOL = re.compile(rb"[\r\n]")


class Unplugged(ConnectionError):
    """The cable is out: the connection is gone and a new one cannot be made yet."""


@dataclasses.dataclass
class Faults:
    """Fault rates of the wire; change them at any time."""

    corrupt: float = 0.0  # per byte, each direction
    drop: float = 0.0  # per frame, each direction
    delay: float = 0.0  # per reply: the firmware is this likely to be slow ...
    delay_s: float = 0.3  # ... by this long (later frames queue behind it: a serial line is FIFO)


@dataclasses.dataclass
class WireStats:
    corrupted_bytes: int = 0
    dropped_to_firmware: int = 0
    dropped_to_host: int = 0
    delayed: int = 0
    unplugs: int = 0
    connections: int = 0


class _Connection:
    """One host's end of the wire: its unfinished line, its queue and its readable bytes."""

    def __init__(self, number: int, observer: bool):
        self.number = number
        self.session = Session(observer=observer)
        self.line = b""  # host bytes of an unfinished line
        self.queue = collections.deque()  # (due time, bytes) from the firmware, in order
        self.ready = bytearray()  # bytes the host can read now


class SimRobot:
    """A simulated robot with its firmware; thread-safe.

    A serial line has one host: `connect()` drops the previous connection (a cable plugged
    into another computer). A shared line (`tenslab sim serve` over TCP) takes more:
    `connect(shared=True)` joins while another host owns motion, as an observer that may
    only read and send ESTOP (protocol.OBSERVER); the firmware's own frames (telemetry,
    events) go to the motion owner.
    """

    def __init__(self, robot, config: SimConfig = SimConfig(), clock=time.monotonic, *, boot: int = 0):
        self.robot, self.config, self.clock = robot, config, clock
        self._origin = clock()
        self.firmware = Firmware(robot, config, self.firmware_time(self._origin), boot=boot)
        self.faults = Faults(config.corrupt, config.drop, config.delay, config.delay_s)
        self.stats = WireStats()
        self._rng = np.random.default_rng([config.seed, 11])
        self._cond = threading.Condition()
        self._connections: dict[int, _Connection] = {}
        self._owner = 0  # number of the connection that owns motion (0: none)
        self._serial = 0
        self._unplugged_until = -math.inf
        self.store = None  # sim:// robots: what it keeps between processes (sim/store.py, set by the registry)

    def firmware_time(self, now: float | None = None) -> float:
        """The firmware's clock at wall time `now` (default: now): it runs `timescale` times the
        wall clock, so motion, the watchdog and telemetry all go that much faster; the wire
        (its delays, an unplugged cable) keeps wall-clock time."""
        now = self.clock() if now is None else now
        return self._origin + (now - self._origin) * self.config.timescale

    def keep(self, store) -> None:
        """Continue from `store` (a sim/store.SimStore) and save every change there from now on."""
        with self._cond:
            self.store = store
            store.restore(self)

    # -- connections -------------------------------------------------------------------
    def connect(self, shared: bool = False) -> int:
        """A new connection; Unplugged while the cable is out. Not shared: every other
        connection is dropped and this one owns motion. Shared: it owns motion if nobody
        does, else it is an observer."""
        with self._cond:
            now = self.clock()
            if now < self._unplugged_until:
                raise Unplugged(f"simulated {self.robot.name}: unplugged for another {self._unplugged_until - now:.2f} s")
            self._pump(now)
            if not shared:
                self._connections.clear()
                self._owner = 0
            self._serial += 1
            observer = self._owner != 0
            self._connections[self._serial] = _Connection(self._serial, observer)
            if not observer:
                self._owner = self._serial
                self.firmware.session = self._connections[self._serial].session
            self.stats.connections += 1
            self._cond.notify_all()
            return self._serial

    def close(self, connection: int) -> None:
        """The host left: whatever it sent that has not acted yet never will."""
        with self._cond:
            self._connections.pop(connection, None)
            if connection == self._owner:
                self._owner = 0
            self._cond.notify_all()

    def alive(self, connection: int) -> bool:
        return connection in self._connections

    def owns_motion(self, connection: int) -> bool:
        return connection == self._owner and connection in self._connections

    def _get(self, connection: int) -> _Connection:
        try:
            return self._connections[connection]
        except KeyError:
            raise Unplugged(f"simulated {self.robot.name}: disconnected") from None

    # -- bytes -------------------------------------------------------------------------
    def write(self, connection: int, data: bytes) -> None:
        with self._cond:
            conn = self._get(connection)
            now = self.clock()
            self._pump(now)
            buffer = conn.line + bytes(data)
            last = max(buffer.rfind(b"\n"), buffer.rfind(b"\r"))
            if last < 0 and len(buffer) > _MAX_LINE:
                last = len(buffer) - 1  # a line that never ends goes on, to be counted and rejected
            conn.line = buffer[last + 1:]
            if last >= 0:
                for line in _lines(buffer[:last + 1]):
                    self._to_firmware(conn, line, now)
            self._pump(now)
            self._cond.notify_all()

    def read(self, connection: int, size: int, timeout: float | None) -> bytes:
        """Up to `size` bytes; waits up to `timeout` s (None: forever) for the first one."""
        deadline = math.inf if timeout is None else self.clock() + timeout
        with self._cond:
            while True:
                conn = self._get(connection)
                now = self.clock()
                self._pump(now)
                if conn.ready:
                    out = bytes(conn.ready[:size])
                    del conn.ready[:size]
                    return out
                if now >= deadline:
                    return b""
                wait = min(deadline - now, _TICK)
                if conn.queue:
                    wait = min(wait, max(conn.queue[0][0] - now, 0.0))
                self._cond.wait(wait)

    def waiting(self, connection: int) -> int:
        with self._cond:
            conn = self._get(connection)
            self._pump(self.clock())
            return len(conn.ready)

    def discard_input(self, connection: int) -> None:
        with self._cond:
            self._get(connection).ready = bytearray()

    def _to_firmware(self, conn: _Connection, line: bytes, now: float) -> None:
        if self._chance(self.faults.drop):
            self.stats.dropped_to_firmware += 1
            return
        # (the caller pumped the firmware's timed output to `now` first, so all of this is the
        # answer to this host's line: its replies and its BADFRAME reports)
        self._send(conn, self.firmware.feed(self._corrupt(line), self.firmware_time(now), conn.session), now)

    def _send(self, conn: _Connection | None, frames, now: float) -> None:
        """Queue firmware frames for one host, through the faults."""
        if conn is None:
            return  # nobody listening: the bytes go nowhere
        for frame in frames:
            if self._chance(self.faults.drop):
                self.stats.dropped_to_host += 1
                continue
            due = now
            if self._chance(self.faults.delay):
                self.stats.delayed += 1
                due += self.faults.delay_s / self.config.timescale  # a slow firmware, on its own clock
            if conn.queue:
                due = max(due, conn.queue[-1][0])
            conn.queue.append((due, self._corrupt(frame)))

    def _pump(self, now: float) -> None:
        if self.store is not None:
            self.store.before(self, now)  # stops another process left for this robot
        self.deliver(self.firmware.advance(self.firmware_time(now)), now)
        for conn in self._connections.values():
            while conn.queue and conn.queue[0][0] <= now:
                conn.ready += conn.queue.popleft()[1]
        if self.store is not None:
            self.store.after(self, now)

    def deliver(self, frames, now: float) -> None:
        """The firmware's own frames (events, telemetry) to the host that owns motion."""
        self._send(self._connections.get(self._owner), frames, now)

    def _chance(self, p: float) -> bool:
        return p > 0 and self._rng.random() < p

    def _corrupt(self, data: bytes) -> bytes:
        p = self.faults.corrupt
        if p <= 0:
            return data
        hit = self._rng.random(len(data)) < p
        if not hit.any():
            return data
        arr = np.frombuffer(data, np.uint8).copy()
        arr[hit] ^= self._rng.integers(1, 256, int(hit.sum()), dtype=np.uint8)
        self.stats.corrupted_bytes += int(hit.sum())
        return arr.tobytes()

    # -- injected faults ---------------------------------------------------------------
    def unplug(self, duration: float) -> None:
        """Pull the cable for `duration` s: every connection dies, reconnecting fails meanwhile."""
        with self._cond:
            self.stats.unplugs += 1
            self._connections.clear()
            self._owner = 0
            self._unplugged_until = self.clock() + duration
            self._cond.notify_all()

    def reset_firmware(self) -> None:
        with self._cond:
            now = self.clock()
            self._pump(now)
            owner = self._connections.get(self._owner)
            replies = self.firmware.reset(self.firmware_time(now))
            if owner is not None:
                owner.line = b""
                self.firmware.session = owner.session = Session()
            for conn in self._connections.values():
                conn.line = b""
            self._send(owner, replies, now)
            self._cond.notify_all()

    def jam(self, channel: int, jammed: bool = True) -> None:
        """Jam (or free) one channel's motor."""
        with self._cond:
            now = self.clock()
            self._pump(now)
            self._send(self._connections.get(self._owner), self.firmware.jam(channel, self.firmware_time(now), jammed), now)
            self._cond.notify_all()

    def noise_to_host(self, data: bytes) -> None:
        """Bytes on the line towards the host that no firmware sent (noise, a half frame)."""
        with self._cond:
            now = self.clock()
            self._pump(now)
            conn = self._connections.get(self._owner)
            if conn is not None:
                conn.queue.append((max(now, conn.queue[-1][0]) if conn.queue else now, bytes(data)))
            self._cond.notify_all()

    def true_d(self) -> np.ndarray:
        """The actuators' true lengths now, m."""
        with self._cond:
            return self.firmware.true_d(self.firmware_time())


def _lines(data: bytes) -> list[bytes]:
    """Complete lines, each with its end-of-line byte(s)."""
    out, start = [], 0
    for match in _EOL.finditer(data):
        out.append(data[start:match.end()])
        start = match.end()
    out.append(data[start:])  # a line cut off at _MAX_LINE: the firmware counts and rejects it
    return [line for line in out if line.strip(b"\r\n")]  # bare ends of line carry nothing
