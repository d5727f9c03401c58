"""Who holds a robot's port, and a way in for an emergency stop from another process.

The process that connects to a robot takes the port's **owner lock**: a file in a per-user
runtime folder (``$XDG_RUNTIME_DIR/tenslab``, else ``/tmp/tenslab-<uid>``), named after the
normalised port URL, locked with ``flock`` (the kernel drops the lock when the process dies,
so a file left by a killed process is known stale) and holding the owner's pid, command and
**control socket**: a Unix-domain socket on which the owner takes one-line requests

    ESTOP     -> {"ok": true, "reply": "OK", "state": "ESTOP", ...}  (sent to the firmware at once)
    STATUS    -> {"ok": true, "pid": ..., "command": ..., "url": ...}

`tenslab estop --port X` asks the owner first (`request_owner`); only when nobody holds the
port does it open the port itself. This is what makes a stop reach a robot whatever holds
the port: a ``sim://`` robot living inside a run's process, a pty two processes would
otherwise read at once, or ``socket://`` (where the server would also take it directly).
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.util
import json
import os
import socket
import sys
import tempfile
import threading
import urllib.parse

import serial

from .errors import TenslabError

_REQUEST_BYTES = 64
SIM_HANDLERS = "tenslab.sim"  # the package holding pyserial's protocol_sim (tenslab.drivers.ports)


def check_url(url: str) -> None:
    """TenslabError (one line) for a port URL pyserial cannot open: an unknown scheme (a typo
    like sokcet://) is caught before anything is created for it."""
    if "://" not in url:
        return  # a device path (/dev/ttyACM0, COM3)
    parts = urllib.parse.urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme == "sim":
        return  # ours (SIM_HANDLERS); looked up without importing the simulator
    try:
        parts.port  # noqa: B018 (urllib checks the number: pyserial would raise a bare ValueError)
    except ValueError:
        raise TenslabError(f"port {url!r}: {parts.netloc.rpartition(':')[2]!r} is not a TCP port "
                           f"(0 .. 65535)") from None
    for package in serial.protocol_handler_packages:
        if package == SIM_HANDLERS:
            continue
        try:
            if importlib.util.find_spec(f"{package}.protocol_{scheme}") is not None:
                return
        except (ImportError, ValueError):
            continue
    raise TenslabError(f"port {url!r}: unknown URL scheme '{scheme}://'; use a device (/dev/ttyACM0), "
                       f"sim://six-rod, socket://127.0.0.1:PORT (tenslab sim serve) or another pyserial URL "
                       f"(rfc2217://, loop://)")


class PortInUse(TenslabError):
    """Another live process holds the port's owner lock."""


def runtime_dir() -> str:
    """A folder only this user can use, for lock files and control sockets."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    path = os.path.join(base, "tenslab") if base and os.path.isdir(base) else os.path.join(
        tempfile.gettempdir(), f"tenslab-{os.getuid()}")
    os.makedirs(path, mode=0o700, exist_ok=True)
    return path


def port_key(url: str) -> str:
    """The port's name for its lock: one name for every spelling of the same port."""
    parts = urllib.parse.urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme == "sim":
        query = urllib.parse.urlencode(sorted(urllib.parse.parse_qsl(parts.query, keep_blank_values=True)))
        return f"sim://{parts.netloc or parts.path}?{query}"
    if scheme and "://" in url:
        host = parts.hostname or ""
        host = "127.0.0.1" if host == "localhost" else host
        return f"{scheme}://{host}:{parts.port}"
    return os.path.realpath(url)  # a device: /dev/serial/by-id/... and /dev/ttyACM0 are one port


def _paths(url: str) -> tuple[str, str]:
    digest = hashlib.sha256(port_key(url).encode()).hexdigest()[:20]
    folder = runtime_dir()
    return os.path.join(folder, f"port-{digest}.lock"), os.path.join(folder, f"port-{digest}.sock")


class PortOwner:
    """This process's hold on a port: the lock and the control socket's server thread.

    `estop` is called (on the control thread) for an ESTOP request and returns a dict for
    the answer. Several holders in one process share one `PortOwner` (`claim`/`release`).
    """

    def __init__(self, url: str, estop):
        self.url, self._estops = url, [estop]
        self.lock_path, self.socket_path = _paths(url)
        try:
            self._file = open(self.lock_path, "a+")
        except OSError as exc:
            raise TenslabError(f"cannot take the lock of port {url}: {self.lock_path}: {exc.strerror}") from None
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            info = _read_info(self._file)
            self._file.close()
            raise PortInUse(f"port {url} is in use by process {info.get('pid', '?')} "
                            f"({info.get('command', 'unknown command')}); `tenslab estop --port {url}` stops its "
                            f"robot") from None
        try:
            os.unlink(self.socket_path)  # left by a process that died holding the port
        except FileNotFoundError:
            pass
        self._server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._server.bind(self.socket_path)
            os.chmod(self.socket_path, 0o600)
            self._server.listen(4)
        except OSError as exc:  # nobody could stop this robot from elsewhere: do not go on
            self._server.close()
            self._file.close()
            raise TenslabError(f"cannot serve the control socket {self.socket_path} of port {url} "
                               f"({exc.strerror or exc}): set XDG_RUNTIME_DIR to a short, writable folder") from None
        self._file.seek(0)
        self._file.truncate()
        json.dump({"pid": os.getpid(), "command": " ".join(["tenslab", *sys.argv[1:]])[:200], "url": url,
                   "socket": self.socket_path}, self._file)
        self._file.flush()
        self._closed = False
        threading.Thread(target=self._serve, name="tenslab-port-control", daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                client, _ = self._server.accept()
            except OSError:
                return  # closed
            with client:
                client.settimeout(1.0)
                try:
                    request = client.recv(_REQUEST_BYTES).decode("ascii", "replace").strip().upper()
                    client.sendall((json.dumps(self._answer(request)) + "\n").encode())
                except OSError:
                    pass

    def _answer(self, request: str) -> dict:
        if request == "ESTOP":
            try:
                return {"ok": True, "pid": os.getpid(), **self._estops[-1]()}
            except Exception as exc:  # noqa: BLE001 (the asker must hear why the stop failed)
                return {"ok": False, "pid": os.getpid(), "error": f"{type(exc).__name__}: {exc}"}
        if request == "STATUS":
            return {"ok": True, "pid": os.getpid(), **_read_info(self._file)}
        return {"ok": False, "error": f"unknown request {request[:20]!r} (ESTOP or STATUS)"}

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._server.close()
        for path in (self.socket_path,):
            try:
                os.unlink(path)
            except FileNotFoundError:
                pass
        self._file.close()  # drops the flock; the file stays (unlinking it would race a new owner)


_HELD: dict[str, list] = {}  # port key -> [PortOwner, holders]
_HELD_LOCK = threading.Lock()


def claim(url: str, estop) -> PortOwner | None:
    """Take (or, within this process, share) the port's owner lock; PortInUse if another process
    holds it. A sim:// robot lives inside its process, so two processes' sim://six-rod are two
    robots: the second goes on without the lock (None), and `tenslab estop` reaches the first."""
    key = port_key(url)
    with _HELD_LOCK:
        held = _HELD.get(key)
        if held is None:
            try:
                held = _HELD[key] = [PortOwner(url, estop), 0]
            except PortInUse:
                if key.startswith("sim://"):
                    return None
                raise
        else:
            held[0]._estops.append(estop)
        held[1] += 1
        return held[0]


def release(owner: PortOwner | None, estop) -> None:
    if owner is None:
        return
    key = port_key(owner.url)
    with _HELD_LOCK:
        held = _HELD.get(key)
        if held is None or held[0] is not owner:
            return
        if estop in owner._estops:
            owner._estops.remove(estop)
        held[1] -= 1
        if held[1] <= 0:
            del _HELD[key]
            owner.close()


def _read_info(file) -> dict:
    try:
        file.seek(0)
        return json.loads(file.read() or "{}")
    except (OSError, ValueError):
        return {}


def find_owner(url: str) -> dict | None:
    """The live owner of a port ({pid, command, url, socket}), or None (no lock, or a stale one)."""
    lock_path, _ = _paths(url)
    try:
        file = open(lock_path)
    except FileNotFoundError:
        return None
    with file:
        try:
            fcntl.flock(file, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return _read_info(file) or {"pid": "?"}  # held: its owner is alive
        fcntl.flock(file, fcntl.LOCK_UN)
        return None  # nobody holds it: a stale file of a process that is gone


def request_owner(owner: dict, request: str, timeout: float = 2.0) -> dict:
    """Ask a port's owner (from find_owner) over its control socket; OSError if it does not answer."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(owner["socket"])
        s.sendall(request.encode("ascii") + b"\n")
        data = b""
        while not data.endswith(b"\n"):
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
    try:
        return json.loads(data)
    except ValueError:
        raise OSError(f"the owner's answer was not understood: {data[:80]!r}") from None
