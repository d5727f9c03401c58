"""Who holds a robot's port, and a way in for an emergency stop from another process.

The process that connects to a robot takes the port's **owner lock**: a file in a per-user
runtime folder (``$XDG_RUNTIME_DIR/tenslab``, else ``tenslab-<uid>`` in the temp folder,
checked: ours, mode 0700, not a link), named after the normalised port URL (a sim:// robot:
its identity, tenslab.simstate), locked with ``flock`` (the kernel drops the lock when the
process dies, so a file left by a killed process is known stale) and holding the owner's
pid, command and **control socket**: a Unix-domain socket on which the owner takes
one-line requests, each connection on its own thread

    ESTOP sent=<unix time> -> {"ok": true, "reply": "OK", "state": "ESTOP", ...}  (sent to the firmware at once)
    STATUS                 -> {"ok": true, "pid": ..., "command": ..., "url": ...}

`tenslab estop --port X` asks the owner first (`holders`, `request_owner`: the socket's
peer must be the lock's process, of this user); see tenslab/cli/estop_cmd.py for what it
does when the owner is silent or nobody holds the port. No numpy and no pyserial here:
this is the start-up of a person's stop.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import stat
import struct
import sys
import threading
import time
import urllib.parse

from .errors import TenslabError
from .simstate import digest, identity

_REQUEST_BYTES = 128
ANSWER_WAIT_S = 0.5  # how long `tenslab estop` waits for the owner before it goes to the robot itself
_PEERCRED = struct.Struct("3i")  # struct ucred: pid, uid, gid


class PortInUse(TenslabError):
    """Another live process holds the port's owner lock."""


def runtime_dir() -> str:
    """A folder only this user can use, for lock files and control sockets: $XDG_RUNTIME_DIR/tenslab,
    else tenslab-<uid> in the temp folder, which anyone could have made first, so it is checked
    (ours, mode 0700, a real folder) and refused otherwise."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    if not (base and os.path.isdir(base)):
        base = os.environ.get("TMPDIR") or "/tmp"
    path = os.path.join(base, "tenslab" if base == os.environ.get("XDG_RUNTIME_DIR") else f"tenslab-{os.getuid()}")
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    except OSError as exc:
        raise TenslabError(f"cannot make the port lock folder {path}: {exc.strerror}") from None
    _check_private(path)
    return path


def _check_private(path: str) -> None:
    info = os.lstat(path)
    fix = "remove it, or set XDG_RUNTIME_DIR to a folder of yours with mode 0700"
    if stat.S_ISLNK(info.st_mode) or not stat.S_ISDIR(info.st_mode):
        raise TenslabError(f"port lock folder {path} is {'a symbolic link' if stat.S_ISLNK(info.st_mode) else 'not a folder'}: "
                           f"not trusted; {fix}")
    if info.st_uid != os.getuid():
        raise TenslabError(f"port lock folder {path} belongs to user id {info.st_uid}, not you ({os.getuid()}): "
                           f"not trusted; {fix}")
    if info.st_mode & 0o077:
        raise TenslabError(f"port lock folder {path} has mode {stat.S_IMODE(info.st_mode):04o} (others may use it): "
                           f"not trusted; chmod 700 it, {fix}")


def port_key(url: str) -> str:
    """The port's name for its lock: one name for every spelling of the same port (a sim://
    robot: its identity, tenslab.simstate; the other options do not make another robot)."""
    parts = urllib.parse.urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme == "sim":
        return identity(url).url
    if scheme and "://" in url:
        host = parts.hostname or ""
        host = "127.0.0.1" if host == "localhost" else host
        return f"{scheme}://{host}:{parts.port}"
    return os.path.realpath(url)  # a device: /dev/serial/by-id/... and /dev/ttyACM0 are one port


def _paths(url: str) -> tuple[str, str]:
    digest_ = digest(port_key(url))
    folder = runtime_dir()
    return os.path.join(folder, f"port-{digest_}.lock"), os.path.join(folder, f"port-{digest_}.sock")


def _open_lock(path: str, flags: int):
    """The lock file, never through a symbolic link (one planted there would have its target
    written)."""
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    except OSError as exc:
        if exc.errno == 40:  # ELOOP: the lock path is a symbolic link
            raise TenslabError(f"port lock {path} is a symbolic link: not trusted; remove it") from None
        raise
    return os.fdopen(fd, "r+" if flags & os.O_RDWR else "r")


def _lock_now(file, tries: int = 3) -> bool:
    """flock LOCK_EX without waiting; a few tries, since `tenslab estop` looking at the lock
    holds it shared for a moment."""
    for attempt in range(tries):
        try:
            fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except OSError:
            if attempt + 1 < tries:
                time.sleep(0.01)
    return False


def peer(sock: socket.socket) -> tuple[int, int]:
    """(pid, uid) of the process at the other end of a Unix-domain socket (SO_PEERCRED)."""
    pid, uid, _ = _PEERCRED.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _PEERCRED.size))
    return pid, uid


class PortOwner:
    """This process's hold on a port: the lock and the control socket's server thread.

    `estop` is called (on a control thread) for an ESTOP request and returns a dict for
    the answer. Several holders in one process share one `PortOwner` (`claim`/`release`).
    `requests` keeps every ESTOP request taken (who, when sent, when received, how late),
    for the run to journal.
    """

    def __init__(self, url: str, estop):
        self.url, self._estops = url, [estop]
        self.requests: list[dict] = []
        self.lock_path, self.socket_path = _paths(url)
        try:
            self._file = _open_lock(self.lock_path, os.O_RDWR | os.O_CREAT)
        except OSError as exc:
            raise TenslabError(f"cannot take the lock of port {url}: {self.lock_path}: {exc.strerror}") from None
        if not _lock_now(self._file):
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
            self._server.listen(16)
        except OSError as exc:  # nobody could stop this robot from elsewhere: do not go on
            self._server.close()
            self._file.close()
            raise TenslabError(f"cannot serve the control socket {self.socket_path} of port {url} "
                               f"({exc.strerror or exc}): set XDG_RUNTIME_DIR to a short, writable folder") from None
        self._file.seek(0)
        self._file.truncate()
        json.dump({"pid": os.getpid(), "command": " ".join(["tenslab", *sys.argv[1:]])[:200], "url": url,
                   "key": port_key(url), "socket": self.socket_path}, self._file)
        self._file.flush()
        self._closed = False
        threading.Thread(target=self._serve, name="tenslab-port-control", daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                client, _ = self._server.accept()
            except OSError:
                return  # closed
            # a thread per asker: an idle or slow one never delays another's ESTOP
            threading.Thread(target=self._serve_one, args=(client,), name="tenslab-port-request", daemon=True).start()

    def _serve_one(self, client: socket.socket) -> None:
        with client:
            client.settimeout(1.0)
            try:
                pid, uid = peer(client)
                if uid != os.getuid():  # (the socket's mode already keeps others out)
                    client.sendall(b'{"ok": false, "error": "not your port"}\n')
                    return
                request = client.recv(_REQUEST_BYTES).decode("ascii", "replace")
                answer = self._answer(request, pid)
                client.sendall((json.dumps(answer) + "\n").encode())
            except OSError:
                pass  # the asker left: an ESTOP it sent was still carried out

    def _answer(self, request: str, pid: int) -> dict:
        words = request.split()
        verb = words[0].upper() if words else ""
        if verb == "ESTOP":
            taken = {"from_pid": pid, "received": time.time(), **_sent(words)}
            taken["late_s"] = round(taken["received"] - taken["sent"], 3) if "sent" in taken else None
            taken["late"] = taken["late_s"] is not None and taken["late_s"] > ANSWER_WAIT_S
            try:
                answer = {"ok": True, "pid": os.getpid(), **self._estops[-1]()}
            except Exception as exc:  # noqa: BLE001 (the asker must hear why the stop failed)
                answer = {"ok": False, "pid": os.getpid(), "error": f"{type(exc).__name__}: {exc}"}
            self.requests.append(taken | {"ok": answer["ok"], "state": answer.get("state")})
            return answer
        if verb == "STATUS":
            return {"ok": True, "pid": os.getpid(), **_read_info(self._file)}
        return {"ok": False, "error": f"unknown request {verb[:20]!r} (ESTOP or STATUS)"}

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._server.close()
        try:
            os.unlink(self.socket_path)
        except FileNotFoundError:
            pass
        self._file.close()  # drops the flock; the file stays (unlinking it would race a new owner)


def _sent(words: list[str]) -> dict:
    for word in words[1:]:
        key, _, value = word.partition("=")
        if key == "sent":
            try:
                return {"sent": float(value)}
            except ValueError:
                pass
    return {}


_HELD: dict[str, list] = {}  # port key -> [PortOwner, holders]
_HELD_LOCK = threading.Lock()


def claim(url: str, estop) -> PortOwner:
    """Take (or, within this process, share) the port's owner lock; PortInUse if another process
    holds it (a sim:// robot too: one robot, its stored state, one process driving it)."""
    key = port_key(url)
    with _HELD_LOCK:
        held = _HELD.get(key)
        if held is None:
            held = _HELD[key] = [PortOwner(url, estop), 0]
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


@contextlib.contextmanager
def locked(url: str):
    """The port's owner lock for a moment, without a control socket: `tenslab estop` writing a
    stop into the stored state of a sim:// robot no process runs, so none opens it meanwhile.
    PortInUse if a process holds it."""
    lock_path, _ = _paths(url)
    with _open_lock(lock_path, os.O_RDWR | os.O_CREAT) as file:
        if not _lock_now(file):
            raise PortInUse(f"port {url} was just opened by process {_read_info(file).get('pid', '?')}")
        file.seek(0)
        file.truncate()
        json.dump({"pid": os.getpid(), "command": " ".join(["tenslab", *sys.argv[1:]])[:200], "url": url,
                   "key": port_key(url)}, file)
        file.flush()
        yield


def held_here(url: str) -> PortOwner | None:
    """This process's hold on the port, if it has one."""
    with _HELD_LOCK:
        held = _HELD.get(port_key(url))
        return held[0] if held else None


def _read_info(file) -> dict:
    try:
        file.seek(0)
        info = json.loads(file.read() or "{}")
    except (OSError, ValueError):
        return {}
    return info if isinstance(info, dict) else {}


def _live_info(path: str) -> dict | None:
    """The info of a lock file whose holder is alive, or None (no file, or a stale one)."""
    try:
        file = _open_lock(path, os.O_RDONLY)
    except FileNotFoundError:
        return None
    with file:
        try:
            fcntl.flock(file, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return _read_info(file) or {"pid": "?"}  # held: its owner is alive
        fcntl.flock(file, fcntl.LOCK_UN)
        return None  # nobody holds it: a stale file of a process that is gone


def find_owner(url: str) -> dict | None:
    """The live owner of a port ({pid, command, url, key, socket}), or None."""
    return _live_info(_paths(url)[0])


def holders(url: str) -> list[dict]:
    """Every live owner of the port a person means: the owner of its lock; for a sim:// URL
    that leaves out seed or name, every process holding a simulated robot it covers
    (`sim://six-rod`: any simulated six-rod)."""
    if urllib.parse.urlsplit(url).scheme.lower() != "sim":
        found = find_owner(url)
        return [found] if found is not None else []
    wanted = identity(url)
    folder = runtime_dir()
    found = []
    for name in sorted(os.listdir(folder)):
        if not name.endswith(".lock"):
            continue
        info = _live_info(os.path.join(folder, name))
        key = (info or {}).get("key") or (info or {}).get("url") or ""
        if key.lower().startswith("sim://") and wanted.covers(identity(key).exact):
            found.append(info)
    return found


class OwnerSilent(OSError):
    """The owner took the request but did not answer in time (frozen, or very busy)."""


def request_owner(owner: dict, request: str, timeout: float = 2.0) -> dict:
    """Ask a port's owner (from find_owner) over its control socket; OwnerSilent when no answer
    came within `timeout`, OSError when it cannot be asked or the socket is not the owner's
    (its peer must be the lock's process, of this user: a stranger answering {"ok": true} is
    not a stop)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(owner["socket"])
        pid, uid = peer(s)
        if uid != os.getuid() or pid != owner.get("pid"):
            raise OSError(f"the control socket {owner['socket']} is served by process {pid} (user id {uid}), "
                          f"not by the port's owner, process {owner.get('pid')}: not trusted")
        s.sendall(f"{request} sent={time.time():.3f}\n".encode("ascii"))
        data = b""
        try:
            while not data.endswith(b"\n"):
                chunk = s.recv(4096)
                if not chunk:
                    break
                data += chunk
        except TimeoutError:
            raise OwnerSilent(f"no answer within {timeout:g} s") from None
    try:
        answer = json.loads(data)
    except ValueError:
        raise OSError(f"the owner's answer was not understood: {data[:80]!r}") from None
    if not isinstance(answer, dict):
        raise OSError(f"the owner's answer was not understood: {data[:80]!r}")
    return answer
