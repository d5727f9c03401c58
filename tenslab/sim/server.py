"""Serving a simulated robot outside the process: loopback TCP and a pty.

* `SimServer`: a TCP server on 127.0.0.1 (never another address); pyserial reaches it as
  ``socket://127.0.0.1:PORT``. Several clients at once, each served as it connects: the
  first owns motion, the others are observers that may read and send ESTOP (and are told
  BUSY for anything else), so `tenslab estop` reaches a robot a run is driving. A client
  that has gone never acts: its bytes are handled as they arrive, never queued for later.
  A disconnect fault closes every client's socket and turns new ones away until it is over.
* `PtyBridge`: a pseudo-terminal whose other end is the robot; open its `path` with any
  serial terminal (e.g. ``python -m serial.tools.miniterm --echo --eol LF /dev/pts/5``) or with
  pyserial. A pty cannot be unplugged: a disconnect fault there loses the bytes meanwhile.
"""

from __future__ import annotations

import json
import os
import select
import socket
import threading
import time
import tty

from ..errors import TenslabError
from .hub import SimRobot, Unplugged

LOOPBACK = ("127.0.0.1", "localhost")
_POLL = 0.005  # s between looks at the firmware's timed output while the host is quiet


def _relay(sim: SimRobot, connection: int, fd: int, recv, send, stop: threading.Event) -> str:
    """Move bytes both ways until the far end leaves, the sim unplugs or `stop`; why it ended."""
    while not stop.is_set():
        if not sim.alive(connection):
            return "unplugged"
        try:
            readable, _, _ = select.select([fd], [], [], _POLL)
            if readable:
                data = recv()
                if not data:
                    return "closed"
                sim.write(connection, data)
            out = sim.read(connection, 65536, 0.0)
            if out:
                send(out)
        except Unplugged:
            return "unplugged"
        except OSError:
            return "closed"
    return "stopped"


class _Served:
    """A serve loop on a thread: start(), stop(), context manager."""

    def __init__(self):
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self):
        self._thread = threading.Thread(target=self.serve_forever, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


class SimServer(_Served):
    """A simulated robot on loopback TCP; `url` is what pyserial opens."""

    def __init__(self, sim: SimRobot, port: int = 0, host: str = "127.0.0.1"):
        if host not in LOOPBACK:
            raise TenslabError(f"the simulator serves on loopback only (127.0.0.1), not {host!r}: "
                               "it has no authentication")
        if not 0 <= port <= 65535:
            raise TenslabError(f"sim serve --port {port}: a TCP port is 1..65535 (0: any free one)")
        super().__init__()
        self.sim = sim
        try:
            self._socket = socket.create_server(("127.0.0.1", port))
        except OSError as exc:
            raise TenslabError(f"cannot listen on 127.0.0.1:{port}: {exc.strerror}") from None
        self.port = self._socket.getsockname()[1]
        self.url = f"socket://127.0.0.1:{self.port}"
        self.clients = 0

    def serve_forever(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self._socket], [], [], 0.05)
            if readable:
                client, _ = self._socket.accept()
                threading.Thread(target=self._serve, args=(client,), name="tenslab-sim-client", daemon=True).start()

    def _serve(self, client: socket.socket) -> None:
        with client:
            try:
                connection = self.sim.connect(shared=True)
            except Unplugged:
                return  # the cable is out: the client is turned away
            self.clients += 1
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                _relay(self.sim, connection, client.fileno(), lambda: client.recv(65536), client.sendall, self._stop)
            finally:
                self.sim.close(connection)

    def _close(self) -> None:
        self._socket.close()


class PtyBridge(_Served):
    """A simulated robot on a pseudo-terminal; `path` is the device to open."""

    def __init__(self, sim: SimRobot):
        super().__init__()
        self.sim = sim
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line editing: the robot sees the bytes sent
        self.path = os.ttyname(self._slave)  # the slave stays open here, so the host may come and go

    def serve_forever(self) -> None:
        while not self._stop.is_set():
            try:
                connection = self.sim.connect()
            except Unplugged:
                self._drain(0.01)
                continue
            try:
                _relay(self.sim, connection, self._master, lambda: os.read(self._master, 65536),
                       lambda data: os.write(self._master, data), self._stop)
            finally:
                self.sim.close(connection)

    def _drain(self, seconds: float) -> None:
        """Bytes sent while the line is down are lost."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            readable, _, _ = select.select([self._master], [], [], max(end - time.monotonic(), 0))
            if readable:
                os.read(self._master, 65536)

    def _close(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


def state_dir() -> str:
    """Where `tenslab sim serve` keeps what a robot would keep in non-volatile memory (the boot
    counter): $TENSLAB_STATE_DIR, else $XDG_STATE_HOME/tenslab, else ~/.local/state/tenslab."""
    path = os.environ.get("TENSLAB_STATE_DIR") or os.path.join(
        os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state"), "tenslab")
    os.makedirs(path, exist_ok=True)
    return path


def last_boot(serial: str) -> int:
    """The boot counter a served robot of this serial number reached last time (0: never served)."""
    try:
        with open(os.path.join(state_dir(), "sim-boots.json")) as f:
            return int(json.load(f).get(serial, 0))
    except (OSError, ValueError, TypeError, AttributeError):
        return 0  # no record yet, or an unreadable one: the counter starts again


def save_boot(serial: str, boot: int) -> None:
    from ..fileio import write_atomic
    path = os.path.join(state_dir(), "sim-boots.json")
    try:
        with open(path) as f:
            boots = json.load(f)
        boots = boots if isinstance(boots, dict) else {}
    except (OSError, ValueError):
        boots = {}
    write_atomic(path, json.dumps(boots | {serial: int(boot)}, indent=1) + "\n")
