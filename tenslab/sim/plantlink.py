"""The plant link v1: a `Plant` served over a Unix socket to a firmware process (docs/firmware.md).

The firmware (the native build's HAL, the simavr harness) is the client; it senses and
drives the same robot body as the Python firmware does in-process. ASCII lines ending in LF,
one request and one reply line each, in order:

    HELLO robot=<name> ch=<n>                    -> OK robot=<name> ch=<n> imu=<0|1> gnd=<0|1>
    SENSE <t_ms> <mv_hex> <p0> ... <p(n-1)>      -> OK len=<l0>,... cur=<c0>,... jam=<hex> [imu=...] [gnd=<hex> gndh=...]
    BYE                                          -> OK (and the plant closes the connection)

Every malformed request is answered `ER <reason words>`: a firmware under development must
never crash the plant (`handle` is total). One firmware at a time: a second connection is
told `ER busy ...` and closed. The plant outlives its clients: a firmware that restarts
says HELLO again and finds the robot where it left it (its clock starting again at 0 is
taken up where the last one stopped).
"""

from __future__ import annotations

import os
import re
import select
import socket
import tempfile
import threading

from ..drivers import protocol
from ..errors import TenslabError
from .config import SimConfig
from .firmware import channel_table
from .plant import Plant

MAX_LINE = 8192  # bytes per request, LF included (48 channels of positions fit many times over)
_INTEGER = re.compile(r"-?[0-9]{1,10}\Z")
_HEX = re.compile(r"[0-9A-Fa-f]{1,12}\Z")
_MAX_T_MS = 2**32 - 1


class PlantError(Exception):
    """A malformed request: its message is the reply's reason words."""


class PlantLink:
    """A Plant behind a Unix-domain socket at `path`; start(), stop(), or a context manager."""

    def __init__(self, robot, config: SimConfig = SimConfig(), path: str | None = None):
        self.robot, self.config = robot, config
        self.channels = channel_table(robot, config)
        self.plant = Plant(robot, config, self.channels, 0.0)
        self._own_dir = None
        if path is None:  # a private directory: nobody else can put a socket in our place
            self._own_dir = tempfile.mkdtemp(prefix="tenslab-plant-")
            path = os.path.join(self._own_dir, "plant.sock")
        self.path = path
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._socket.bind(path)
        except OSError as exc:
            raise TenslabError(f"plant link {path}: cannot listen there ({exc.strerror})") from None
        self._socket.listen(2)
        self._lock = threading.Lock()  # the plant: one request at a time (and jam() from elsewhere)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._client: socket.socket | None = None
        self._hello = False
        self._t_base = 0.0  # plant seconds at the present client's t_ms = 0
        self._last_t = 0.0  # plant seconds of the last SENSE (time never runs backwards)
        self.requests = 0
        self.errors = 0

    # -- the protocol (total: every line gets a reply, nothing raises) -------------------
    def handle(self, line: bytes) -> str:
        """The reply line (without LF) to one request line (without LF)."""
        self.requests += 1
        try:
            with self._lock:
                return self._dispatch(line)
        except PlantError as exc:
            self.errors += 1
            return f"ER {exc}"
        except Exception as exc:  # noqa: BLE001 (a plant bug is answered, the link keeps serving)
            self.errors += 1
            return f"ER internal {type(exc).__name__}"

    def _dispatch(self, line: bytes) -> str:
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            raise PlantError("charset: only printable ASCII") from None
        if not text.isprintable():
            raise PlantError("charset: only printable ASCII")
        words = text.split()
        if not words:
            raise PlantError("syntax: empty request")
        verb, args = words[0], words[1:]
        if verb == "HELLO":
            return self._hello_reply(args)
        if verb == "SENSE":
            return self._sense(args)
        if verb == "BYE":
            self._expect(args, 0, "BYE")
            self._hello = False
            return "OK"
        raise PlantError(f"unknown verb {verb[:16]} (HELLO, SENSE, BYE)")

    def _expect(self, args, n: int, verb: str) -> None:
        if len(args) != n:
            raise PlantError(f"syntax: {verb} takes {n} arguments, got {len(args)}")

    def _hello_reply(self, args) -> str:
        self._expect(args, 2, "HELLO")
        fields = dict(arg.partition("=")[::2] for arg in args)
        robot, ch = fields.get("robot"), fields.get("ch")
        if robot is None or ch is None:
            raise PlantError("syntax: HELLO robot=<name> ch=<n>")
        if robot != self.robot.name:
            raise PlantError(f"robot mismatch: the plant is {self.robot.name}, the firmware is {robot[:32]}")
        if ch != str(len(self.channels)):
            raise PlantError(f"channel mismatch: the plant has ch={len(self.channels)}, the firmware ch={ch[:8]}")
        self._hello = True
        self._t_base = self._last_t  # a restarted firmware's clock starts at 0: the plant's goes on
        imu = int(self.config.imu)
        gnd = int(self.plant.ground() is not None)
        return f"OK robot={self.robot.name} ch={len(self.channels)} imu={imu} gnd={gnd}"

    def _sense(self, args) -> str:
        if not self._hello:
            raise PlantError("no HELLO yet: HELLO robot=<name> ch=<n> first")
        n = len(self.channels)
        self._expect(args, 2 + n, "SENSE")
        t_ms = _integer(args[0], "t_ms", 0, _MAX_T_MS)
        if not _HEX.match(args[1]) or int(args[1], 16) >> n:
            raise PlantError(f"range: mv={args[1][:16]} is not a hex mask of {n} channels")
        moving = protocol.hex_to_mask(args[1], n)
        units = [_integer(p, f"p{i}", *self._plausible(i)) for i, p in enumerate(args[2:])]
        t = self._t_base + t_ms / 1000.0
        if t < self._last_t - 1e-9:
            raise PlantError(f"time: t_ms={t_ms} is before the last SENSE")
        self._last_t = t
        return _reply(self.plant.sense(t, moving, units))

    def _plausible(self, i: int) -> tuple[int, int]:
        """A position sensor may read a little beyond the limits, never a span away from them
        (that is a firmware bug, and it would tear the simulated robot apart)."""
        ch = self.channels[i]
        span = ch.hi - ch.lo
        return ch.lo - span, ch.hi + span

    def jam(self, channel: int, jammed: bool = True) -> None:
        """Inject a stall: the firmware's motor on `channel` makes no progress (SENSE jam=)."""
        with self._lock:
            self.plant.jam(channel, jammed)

    # -- the socket ------------------------------------------------------------------------
    def start(self) -> "PlantLink":
        self._thread = threading.Thread(target=self.serve_forever, name="tenslab-plant-link", daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self._socket], [], [], 0.05)
            if not readable:
                continue
            try:
                client, _ = self._socket.accept()
            except OSError:
                return  # the socket closed under us: stop() was called
            if self._client is not None:
                self.errors += 1
                _send_and_close(client, "ER busy: another firmware is connected to this plant")
                continue
            self._client = client
            threading.Thread(target=self._serve, args=(client,), name="tenslab-plant-client", daemon=True).start()

    def _serve(self, client: socket.socket) -> None:
        buffer, skipping = b"", False
        try:
            while not self._stop.is_set():
                readable, _, _ = select.select([client], [], [], 0.05)
                if not readable:
                    continue
                data = client.recv(65536)
                if not data:
                    return
                buffer += data
                while b"\n" in buffer:
                    line, buffer = buffer.split(b"\n", 1)
                    if skipping:  # the end of a line that was too long: answered already
                        skipping = False
                        continue
                    reply = self.handle(line.rstrip(b"\r")) if len(line) < MAX_LINE else self._too_long()
                    client.sendall(reply.encode("ascii") + b"\n")
                    if reply == "OK" and line.strip() == b"BYE":
                        return
                if len(buffer) >= MAX_LINE:  # one reply per line, also for a line that never ends
                    client.sendall(self._too_long().encode("ascii") + b"\n")
                    buffer, skipping = b"", True
        except OSError:
            return  # the firmware went away mid-line
        finally:  # (released before the close: a firmware that sees the close may reconnect at once)
            self._client = None
            self._hello = False
            client.close()

    def _too_long(self) -> str:
        self.errors += 1
        return f"ER too-long: a request is at most {MAX_LINE} bytes"

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._socket.close()
        try:
            os.unlink(self.path)
            if self._own_dir:
                os.rmdir(self._own_dir)
        except OSError:
            pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def _integer(text: str, name: str, lo: int, hi: int) -> int:
    if not _INTEGER.match(text):
        raise PlantError(f"syntax: {name}={text[:16]} is not an integer")
    value = int(text)
    if not lo <= value <= hi:
        raise PlantError(f"range: {name}={value} outside {lo}..{hi}")
    return value


def _reply(reading) -> str:
    words = ["OK", "len=" + ",".join(reading.lengths), "cur=" + ",".join(map(str, reading.currents)),
             "jam=" + protocol.mask_to_hex(reading.jammed)]
    if reading.imu is not None:
        words.append("imu=" + ",".join(map(str, reading.imu)))
    if reading.ground is not None:
        words += [f"gnd={reading.ground[0]}", f"gndh={reading.ground[1]}"]
    return " ".join(words)


def _send_and_close(client: socket.socket, line: str) -> None:
    try:
        client.sendall(line.encode("ascii") + b"\n")
    except OSError:
        pass
    client.close()

