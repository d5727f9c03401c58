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
from .firmware import Firmware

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


class SimRobot:
    """A simulated robot with its firmware; thread-safe."""

    def __init__(self, robot, config: SimConfig = SimConfig(), clock=time.monotonic):
        self.robot, self.config, self.clock = robot, config, clock
        self._origin = clock()
        self.firmware = Firmware(robot, config, self.firmware_time(self._origin))
        self.faults = Faults(config.corrupt, config.drop, config.delay, config.delay_s)
        self.stats = WireStats()
        self._rng = np.random.default_rng([config.seed, 11])
        self._cond = threading.Condition()
        self._connection = 0  # id of the live connection (0: none)
        self._serial = 0
        self._unplugged_until = -math.inf
        self._line = b""  # host bytes of an unfinished line
        self._queue = collections.deque()  # (due time, bytes) from the firmware, in order
        self._ready = bytearray()  # bytes the host can read now

    def firmware_time(self, now: float | None = None) -> float:
        """The firmware's clock at wall time `now` (default: now): it runs `timescale` times the
        wall clock, so motion, the watchdog and telemetry all go that much faster; the wire
        (its delays, an unplugged cable) keeps wall-clock time."""
        now = self.clock() if now is None else now
        return self._origin + (now - self._origin) * self.config.timescale

    # -- connections -------------------------------------------------------------------
    def connect(self) -> int:
        """A new connection (the previous one, if any, is dropped); Unplugged while the cable is out."""
        with self._cond:
            now = self.clock()
            if now < self._unplugged_until:
                raise Unplugged(f"simulated {self.robot.name}: unplugged for another {self._unplugged_until - now:.2f} s")
            self._pump(now)
            self._serial += 1
            self._connection = self._serial
            self._flush()
            self.stats.connections += 1
            self._cond.notify_all()
            return self._connection

    def close(self, connection: int) -> None:
        with self._cond:
            if connection == self._connection:
                self._connection = 0
                self._flush()
            self._cond.notify_all()

    def alive(self, connection: int) -> bool:
        return connection == self._connection

    def _check(self, connection: int) -> None:
        if connection != self._connection:
            raise Unplugged(f"simulated {self.robot.name}: disconnected")

    def _flush(self) -> None:
        self._line, self._ready = b"", bytearray()
        self._queue.clear()

    # -- bytes -------------------------------------------------------------------------
    def write(self, connection: int, data: bytes) -> None:
        with self._cond:
            self._check(connection)
            now = self.clock()
            self._pump(now)
            buffer = self._line + bytes(data)
            last = max(buffer.rfind(b"\n"), buffer.rfind(b"\r"))
            if last < 0 and len(buffer) > _MAX_LINE:
                last = len(buffer) - 1
            self._line = buffer[last + 1:]
            if last >= 0:
                for line in _lines(buffer[:last + 1]):
                    self._to_firmware(line, now)
            self._pump(now)
            self._cond.notify_all()

    def read(self, connection: int, size: int, timeout: float | None) -> bytes:
        """Up to `size` bytes; waits up to `timeout` s (None: forever) for the first one."""
        deadline = math.inf if timeout is None else self.clock() + timeout
        with self._cond:
            while True:
                self._check(connection)
                now = self.clock()
                self._pump(now)
                if self._ready:
                    out = bytes(self._ready[:size])
                    del self._ready[:size]
                    return out
                if now >= deadline:
                    return b""
                wait = min(deadline - now, _TICK)
                if self._queue:
                    wait = min(wait, max(self._queue[0][0] - now, 0.0))
                self._cond.wait(wait)

    def waiting(self, connection: int) -> int:
        with self._cond:
            self._check(connection)
            self._pump(self.clock())
            return len(self._ready)

    def discard_input(self, connection: int) -> None:
        with self._cond:
            self._check(connection)
            self._ready = bytearray()

    def _to_firmware(self, line: bytes, now: float) -> None:
        if self._chance(self.faults.drop):
            self.stats.dropped_to_firmware += 1
            return
        self._send(self.firmware.feed(self._corrupt(line), self.firmware_time(now)), now)

    def _send(self, frames, now: float) -> None:
        """Queue firmware frames for the host, through the faults."""
        for frame in frames:
            if not self._connection:
                return  # nobody listening: the bytes go nowhere
            if self._chance(self.faults.drop):
                self.stats.dropped_to_host += 1
                continue
            due = now
            if self._chance(self.faults.delay):
                self.stats.delayed += 1
                due += self.faults.delay_s / self.config.timescale  # a slow firmware, on its own clock
            if self._queue:
                due = max(due, self._queue[-1][0])
            self._queue.append((due, self._corrupt(frame)))

    def _pump(self, now: float) -> None:
        self._send(self.firmware.advance(self.firmware_time(now)), now)
        while self._queue and self._queue[0][0] <= now:
            self._ready += self._queue.popleft()[1]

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
        """Pull the cable for `duration` s: the connection dies, reconnecting fails meanwhile."""
        with self._cond:
            self.stats.unplugs += 1
            self._connection = 0
            self._unplugged_until = self.clock() + duration
            self._flush()
            self._cond.notify_all()

    def reset_firmware(self) -> None:
        with self._cond:
            now = self.clock()
            self._pump(now)
            self._line = b""
            self._send(self.firmware.reset(self.firmware_time(now)), now)
            self._cond.notify_all()

    def jam(self, channel: int, jammed: bool = True) -> None:
        """Jam (or free) one channel's motor."""
        with self._cond:
            now = self.clock()
            self._pump(now)
            self._send(self.firmware.jam(channel, self.firmware_time(now), jammed), now)
            self._cond.notify_all()

    def noise_to_host(self, data: bytes) -> None:
        """Bytes on the line towards the host that no firmware sent (noise, a half frame)."""
        with self._cond:
            now = self.clock()
            self._pump(now)
            self._queue.append((max(now, self._queue[-1][0]) if self._queue else now, bytes(data)))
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
    return [line for line in out if line.strip(b"\r\n")]  # bare ends of line carry nothing
