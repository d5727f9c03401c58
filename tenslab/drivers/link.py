"""The link: requests and replies over any pyserial port (docs/protocol.md, "Host behaviour").

    >>> link = Link.open("sim://six-rod?seed=1")      # or socket://127.0.0.1:7777, /dev/ttyACM0
    >>> link.request("STAT").fields["st"]
    'READY'

One request is in flight at a time (the firmware answers in order; a microcontroller needs
one receive buffer). A reader thread decodes everything the port delivers: the reply whose
id matches completes the request, replies to ids no longer waited for (late duplicates of a
retry) are counted and dropped, id-0 frames are telemetry and events. A request either
returns a `Reply`, raises `FirmwareError` (the firmware said no) or raises a `LinkError`:
exactly one outcome each.

Idempotent commands (protocol.IDEMPOTENT) are sent again, with the same id, after a timeout
or at once after a damaged frame arrives (a NAK: the firmware reports frames it rejected,
the host's own decoder reports damaged replies). When the port fails, the link reopens it
through its port factory, repeats the handshake and notices a firmware reset by its boot
number. A heartbeat thread sends PING when the link has been quiet for a quarter of the
firmware's watchdog time.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time

from ..errors import InvalidValue
from . import protocol
from .codec import BadFrame, Decoder, Frame, encode
from .errors import DriverError, FirmwareError, LinkDown, LinkError, LinkTimeout
from .ports import check_url, open_port

PortError = OSError  # pyserial's SerialException is an OSError; so are socket and pty failures


@dataclasses.dataclass
class LinkStats:
    """Counters of one link's life (all since it was created)."""

    requests: int = 0  # commands asked of the link
    replied: int = 0  # ... that ended with a reply (OK or a firmware error)
    failed: int = 0  # ... that ended with a LinkError
    attempts: int = 0  # frames sent: first tries and retries
    retries: int = 0
    timeouts: int = 0  # attempts that waited out their timeout
    naks: int = 0  # attempts cut short by a damaged frame
    bad_frames: int = 0  # damaged frames (checksum, framing, length) and runs of garbage received
    garbage_bytes: int = 0  # bytes outside any frame
    stale_replies: int = 0  # replies to an id no longer waited for
    unsolicited: int = 0  # id-0 frames (telemetry, events)
    disconnects: int = 0
    reconnects: int = 0
    firmware_resets: int = 0  # boot number changed
    heartbeats: int = 0
    heartbeat_failures: int = 0
    listener_errors: int = 0  # exceptions raised by link.listeners (caught: the reader goes on)


@dataclasses.dataclass(frozen=True)
class Reply:
    """A successful reply: positional values and ``key=value`` fields, as strings."""

    verb: str  # the request's verb
    frame: Frame
    values: tuple[str, ...]
    fields: dict

    @classmethod
    def of(cls, verb: str, frame: Frame) -> "Reply":
        values, fields = protocol.split_fields(frame.args)
        return cls(verb, frame, tuple(values), fields)


class _Pending:
    def __init__(self, frame_id: int):
        self.id = frame_id
        self.reply: Frame | None = None
        self.nak = False


class Link:
    """Requests over a port made by `port_factory()` (an open pyserial-like port)."""

    def __init__(self, port_factory, *, timeout: float = 0.25, retries: int = 3, handshake_retries: int = 24,
                 heartbeat: float | bool | None = None, reconnect_timeout: float = 3.0,
                 read_timeout: float = 0.01, url: str | None = None):
        """timeout: per attempt, s. retries: extra attempts of an idempotent command.
        heartbeat: PING interval in s; None: a quarter of the firmware's watchdog; False: off.
        reconnect_timeout: how long to keep reopening a failed port before LinkDown.
        handshake_retries: extra attempts of each handshake read (HELLO, CHAN): they change
        nothing, and a connection must come up through the faults a session survives."""
        if not (0 < timeout < math.inf) or retries < 0 or handshake_retries < 0 or reconnect_timeout < 0:
            raise InvalidValue("timeout must be > 0 and finite, retries and reconnect_timeout >= 0")
        self._factory = port_factory
        self.url = url  # what was opened (Link.open), for messages and the port's owner lock
        self._owner = None  # (PortOwner, its estop callable) while this link owns the port
        self.timeout, self.retries, self.reconnect_timeout = timeout, retries, reconnect_timeout
        self.handshake_retries = max(retries, handshake_retries)
        self._read_timeout = read_timeout
        self.stats = LinkStats()
        self.hello: dict = {}
        self.boot: str | None = None  # the firmware's boot number, as it said it
        self.telemetry: tuple[float, Frame] | None = None  # (host time, latest TEL frame)
        self.events: list[tuple[float, Frame]] = []  # unsolicited frames other than TEL, latest last
        self.listeners: list = []  # callables(frame) run on the reader thread for id-0 frames
        self._lock = threading.RLock()  # one request at a time
        self._write_lock = threading.Lock()  # whole frames on the wire, also an emergency stop's
        self._id_lock = threading.Lock()
        self._urgent: dict[int, _Pending] = {}  # emergency stops sent past the request in flight, by id
        self._cond = threading.Condition()  # guards the fields below; signals replies and faults
        self._pending: _Pending | None = None
        self._port = None
        self._generation = 0
        self._down = True
        self._down_reason: Exception | None = None
        self._closed = False
        self._next_id = 0
        self._last_tx = time.monotonic()
        self._stop = threading.Event()
        with self._lock:
            self._connect(deadline=time.monotonic())  # first open: one try, then fail loudly
        self.heartbeat = self._heartbeat_interval(heartbeat)
        self._heartbeat_thread = None
        if self.heartbeat:
            self._heartbeat_thread = threading.Thread(target=self._heartbeat_loop, name="tenslab-heartbeat",
                                                      daemon=True)
            self._heartbeat_thread.start()

    @classmethod
    def open(cls, url: str, *, baudrate: int = 115200, own: bool = False, **kwargs) -> "Link":
        """A link over a pyserial URL or device path (sim://, socket://, /dev/tty...).

        own: take the port's owner lock first (tenslab.portowner): PortInUse if another
        process holds it; while this link is open, `tenslab estop` from anywhere reaches the
        robot through it."""
        check_url(url)
        if not own:
            return cls(lambda: open_port(url, baudrate=baudrate), url=url, **kwargs)
        from .. import portowner as owner
        holder = _OwnerEstop()
        port_owner = owner.claim(url, holder)
        try:
            link = cls(lambda: open_port(url, baudrate=baudrate), url=url, **kwargs)
        except BaseException:
            owner.release(port_owner, holder)
            raise
        holder.link = link
        link._owner = (port_owner, holder)
        return link

    # -- requests ----------------------------------------------------------------------
    def request(self, verb: str, *args, timeout: float | None = None, idempotent: bool | None = None,
                retries: int | None = None) -> Reply:
        """Send one command and return its reply; FirmwareError or LinkError otherwise.
        retries: extra attempts of an idempotent command (default: the link's)."""
        idempotent = protocol.retryable(verb, args) if idempotent is None else idempotent
        timeout = self.timeout if timeout is None else timeout
        retries = self.retries if retries is None else retries
        with self._lock:
            self.stats.requests += 1
            try:
                frame = self._transact(verb, args, timeout, 1 + retries if idempotent else 1)
            except LinkError:
                self.stats.failed += 1
                raise
            self.stats.replied += 1
        if frame.verb == "ER":
            raise _firmware_error(verb, frame)
        return Reply.of(verb, frame)

    def _transact(self, verb, args, timeout, attempts) -> Frame:
        if self._closed:
            raise LinkError(f"{verb}: the link is closed")
        frame_id = self._new_id()
        data = encode(frame_id, verb, *args)
        outcome = "not sent"
        for attempt in range(attempts):
            if attempt:
                self.stats.retries += 1
            self._ensure_connected()
            outcome = self._exchange(frame_id, data, timeout)
            if isinstance(outcome, Frame):
                return outcome
        if outcome == "down":
            raise LinkDown(f"{verb} #{frame_id}: the port failed ({self._down_reason}); "
                           f"{'not retried (not idempotent)' if attempts == 1 else f'{attempts} attempts'}")
        raise LinkTimeout(f"{verb} #{frame_id}: no valid reply after {attempts} attempt(s) of {timeout:g} s "
                          f"(last: {outcome})" + ("; not retried (not idempotent)" if attempts == 1 else ""))

    def _new_id(self) -> int:
        with self._id_lock:
            self._next_id = self._next_id % protocol.MAX_ID + 1  # 1..MAX_ID; 0 is the firmware's own
            return self._next_id

    def emergency_stop(self, timeout: float | None = None, attempts: int = 4, port_wait: float = 1.0) -> Reply:
        """ESTOP now, from any thread, without waiting for the request in flight (it may be a
        ramp step or a reading with retries): the frame goes out between two frames of the
        other thread and its reply is matched by its own id. Every attempt has the same id, so
        a firmware's reply cache counts a retried stop once; several stops at once each wait
        for their own reply. While the port is being reopened it waits up to `port_wait` s for
        it (reopening it itself when no request is doing so). LinkError if it gets no reply."""
        timeout = self.timeout if timeout is None else timeout
        urgent = _Pending(self._new_id())
        data = encode(urgent.id, "ESTOP")
        try:
            for _ in range(attempts):
                port = self._port_for_estop(port_wait)
                with self._cond:
                    self._urgent[urgent.id] = urgent
                try:
                    with self._write_lock:
                        port.write(data)
                except PortError as exc:
                    self._mark_down(port, exc)
                    raise LinkDown(f"ESTOP: the port failed ({exc})") from None
                deadline = time.monotonic() + timeout
                with self._cond:
                    while urgent.reply is None and not self._down and time.monotonic() < deadline:
                        self._cond.wait(deadline - time.monotonic())
                if urgent.reply is not None:
                    if urgent.reply.verb == "ER":
                        raise _firmware_error("ESTOP", urgent.reply)
                    return Reply.of("ESTOP", urgent.reply)
        finally:
            with self._cond:
                self._urgent.pop(urgent.id, None)
        raise LinkTimeout(f"ESTOP: no valid reply after {attempts} attempt(s) of {timeout:g} s")

    def _port_for_estop(self, wait: float):
        """The open port; while it is down, wait up to `wait` s for it to come back: a request in
        flight reopens it, or this thread does when none holds the link. LinkDown after that."""
        deadline = time.monotonic() + wait
        while True:
            with self._cond:
                if self._closed:
                    raise LinkDown("ESTOP: the link is closed")
                if not self._down:
                    return self._port
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LinkDown(f"ESTOP: the link is down ({self._down_reason}) and did not come back in {wait:g} s")
            if self._lock.acquire(blocking=False):  # nobody is reopening the port: do it here
                try:
                    if self._down and not self._closed:
                        self._connect(deadline=deadline)
                        self.stats.reconnects += 1
                except LinkError:
                    pass  # the loop reports it once the wait is over
                finally:
                    self._lock.release()
            else:
                with self._cond:
                    self._cond.wait(min(left, 0.02))

    def _exchange(self, frame_id: int, data: bytes, timeout: float):
        """One attempt: a reply Frame, or "timeout" / "nak" / "down"."""
        pending = _Pending(frame_id)
        with self._cond:
            if self._down:
                return "down"
            port, self._pending = self._port, pending
        try:
            self.stats.attempts += 1
            try:
                with self._write_lock:
                    port.write(data)
                self._last_tx = time.monotonic()
            except PortError as exc:
                self._mark_down(port, exc)
            deadline = time.monotonic() + timeout
            with self._cond:
                while pending.reply is None and not pending.nak and not self._down:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        self.stats.timeouts += 1
                        return "timeout"
                    self._cond.wait(left)
                if pending.reply is not None:
                    return pending.reply
                if pending.nak:
                    self.stats.naks += 1
                    return "nak"
                return "down"
        finally:
            with self._cond:
                self._pending = None

    # -- the port and its reader -------------------------------------------------------
    def _ensure_connected(self) -> None:
        if self._down:
            self._connect(deadline=time.monotonic() + self.reconnect_timeout)
            self.stats.reconnects += 1

    def _connect(self, deadline: float) -> None:
        """Open a port and shake hands, retrying until `deadline`; LinkDown if it cannot."""
        self._drop_port()
        pause, reason = 0.01, None
        while True:
            try:
                port = self._factory()
            except PortError as exc:
                reason = exc
            else:
                self._start_reader(port)
                try:
                    self._shake_hands()
                    return
                except LinkError as exc:
                    reason = exc
                    self._drop_port()
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkDown(f"could not open the port: {reason}")
            time.sleep(min(pause, left))
            pause = min(2 * pause, 0.2)

    def _shake_hands(self) -> None:
        frame_id = self._new_id()
        data = encode(frame_id, "HELLO")
        for _ in range(1 + self.handshake_retries):
            frame = self._exchange(frame_id, data, self.timeout)
            if frame == "down":
                raise LinkDown(f"the port failed during the handshake ({self._down_reason})")
            if isinstance(frame, Frame):
                break
        else:
            raise LinkTimeout(f"no valid reply to HELLO after {1 + self.handshake_retries} attempts of {self.timeout:g} s: "
                              f"is a tenslab firmware (protocol v{protocol.PROTOCOL_VERSION}) on this port?")
        if frame.verb != "OK":  # a LinkError, not a FirmwareError: the link cannot be used at all
            raise LinkError(f"the firmware refused the handshake: {_firmware_error('HELLO', frame)}")
        fields = protocol.split_fields(frame.args)[1]
        if fields.get("proto") != str(protocol.PROTOCOL_VERSION):
            raise LinkError(f"the firmware speaks protocol {fields.get('proto')!r}; "
                            f"this host speaks {protocol.PROTOCOL_VERSION}")
        self.hello = fields
        self._note_boot(fields.get("boot"))

    def _start_reader(self, port) -> None:
        with self._cond:
            self._port, self._down, self._down_reason = port, False, None
            self._generation += 1
            generation = self._generation
            self._cond.notify_all()  # an emergency stop may be waiting for the port
        port.timeout = self._read_timeout
        threading.Thread(target=self._read_loop, args=(port, generation), name="tenslab-link-reader",
                         daemon=True).start()

    def _drop_port(self) -> None:
        with self._cond:
            port, self._port, self._down = self._port, None, True
            self._generation += 1
            self._cond.notify_all()
        if port is not None:
            try:
                port.close()
            except Exception:  # a failed port may fail to close too; it is gone either way
                pass

    def _mark_down(self, port, exc: Exception) -> None:
        with self._cond:
            if port is self._port and not self._down:
                self._down, self._down_reason = True, exc
                self.stats.disconnects += 1
                self._cond.notify_all()

    def _read_loop(self, port, generation: int) -> None:
        decoder = Decoder()
        while True:
            with self._cond:
                if generation != self._generation or self._closed:
                    return
            try:
                data = self._read_available(port)
                if data:
                    garbage = decoder.garbage_bytes
                    items = decoder.feed(data)
                    self.stats.garbage_bytes += decoder.garbage_bytes - garbage
                    self._dispatch(items)
            except Exception as exc:  # SerialException, OSError, a port closed under us, or a bug here:
                self._mark_down(port, exc)  # never a reader that died silently: down, and reopened
                return

    def _read_available(self, port) -> bytes:
        """Wait up to the read timeout for a byte, then take whatever else has arrived.

        (pyserial's socket:// reports in_waiting as 0 or 1, so `read(in_waiting)` would read a
        reply byte by byte; a non-blocking read takes the rest in one call on every port type.)
        """
        data = port.read(1)
        if data:
            port.timeout = 0
            try:
                data += port.read(4 * protocol.MAX_FRAME)
            finally:
                port.timeout = self._read_timeout
        return data

    def _dispatch(self, items) -> None:
        unsolicited = []
        with self._cond:
            for item in items:
                pending = self._pending
                if isinstance(item, BadFrame):
                    self.stats.bad_frames += 1
                    if pending is not None:
                        pending.nak = True
                elif item.id == protocol.UNSOLICITED_ID:
                    self.stats.unsolicited += 1
                    if item.verb == "ER" and item.args[:1] == (str(int(protocol.Err.BADFRAME)),) and pending:
                        pending.nak = True  # the firmware rejected a frame: most likely ours
                    unsolicited.append(item)
                elif item.id in self._urgent and item.verb in ("OK", "ER"):
                    self._urgent[item.id].reply = item
                elif pending is not None and item.id == pending.id and item.verb in ("OK", "ER"):
                    pending.reply = item
                else:
                    self.stats.stale_replies += 1
            self._cond.notify_all()
        for frame in unsolicited:
            self._unsolicited(frame)

    def _unsolicited(self, frame: Frame) -> None:
        now = time.time()
        if frame.verb == "TEL":
            self.telemetry = (now, frame)
        else:
            self.events = [*self.events[-99:], (now, frame)]
            if frame.verb == "EV" and frame.args[:1] == ("BOOT",):
                self._note_boot(protocol.split_fields(frame.args)[1].get("boot"))
        for listener in list(self.listeners):
            try:
                listener(frame)
            except Exception:  # noqa: BLE001 (someone else's callback must not stop the replies)
                self.stats.listener_errors += 1

    def _note_boot(self, boot) -> None:
        if boot is None:
            return
        if self.boot is not None and str(boot) != str(self.boot):
            self.stats.firmware_resets += 1
        self.boot = boot

    # -- heartbeat ---------------------------------------------------------------------
    def _heartbeat_interval(self, heartbeat) -> float:
        if heartbeat is False or heartbeat == 0:
            return 0.0
        if heartbeat is None or heartbeat is True:
            watchdog_s = float(self.hello.get("wd", 1000)) / 1000.0 / self.timescale  # wall-clock seconds
            return min(max(watchdog_s / 4.0, 0.005), 1.0)
        return float(heartbeat)

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(self.heartbeat / 4.0):
            if time.monotonic() - self._last_tx < self.heartbeat:
                continue
            if not self._lock.acquire(blocking=False):
                continue  # a request is in flight: the link is not quiet
            try:
                self.request("PING")
                self.stats.heartbeats += 1
            except LinkError:
                self.stats.heartbeat_failures += 1
            except Exception:  # noqa: BLE001 (the heartbeat must never die of a firmware error)
                self.stats.heartbeat_failures += 1
            finally:
                self._lock.release()

    def pause_heartbeat(self, paused: bool = True) -> None:
        """Stop (or resume) sending heartbeats, e.g. to let the watchdog trip on purpose."""
        if paused:
            self._stop.set()
            if self._heartbeat_thread is not None:
                self._heartbeat_thread.join()
            self._heartbeat_thread = None
        elif self.heartbeat and self._heartbeat_thread is None:
            self._stop = threading.Event()
            self._heartbeat_thread = threading.Thread(target=self._heartbeat_loop, daemon=True)
            self._heartbeat_thread.start()

    # -- lifetime ----------------------------------------------------------------------
    def close(self) -> None:
        """End the session: BYE (so the firmware's watchdog does not latch WDOG in the silence
        that follows a clean close; one try, any answer), then close the port."""
        self.pause_heartbeat()
        with self._lock:
            if not self._closed and not self._down:
                try:
                    self._transact("BYE", (), self.timeout, 1)
                except LinkError:
                    pass  # the firmware will see silence and latch WDOG: safe, and reported next time
            self._closed = True
            self._drop_port()
        if self._owner is not None:
            from .. import portowner as owner
            owner.release(*self._owner)
            self._owner = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def timescale(self) -> float:
        """How many times the wall clock the firmware's clock runs (HELLO's ``ts``: a simulated
        robot with ``timescale=``; 1 for a real one)."""
        try:
            scale = float(self.hello.get("ts", 1))
        except ValueError:
            return 1.0
        return scale if math.isfinite(scale) and scale > 0 else 1.0

    @property
    def connected(self) -> bool:
        return not self._down


class _OwnerEstop:
    """What the port's owner does for an ESTOP request from another process."""

    link: Link | None = None

    def __call__(self) -> dict:
        if self.link is None:
            raise LinkDown("the link is still connecting")
        started = time.monotonic()
        self.link.emergency_stop()
        answered = time.monotonic()
        try:
            state = self.link.request("STAT", timeout=self.link.timeout).fields.get("st", "?")
        except DriverError:
            state = "?"
        return {"reply": "OK", "state": state, "firmware_ms": round((answered - started) * 1000, 1)}


def _firmware_error(verb: str, frame: Frame) -> FirmwareError:
    args = frame.args
    try:
        code = int(args[0])
    except (IndexError, ValueError):
        code = int(protocol.Err.INTERNAL)
    name = args[1] if len(args) > 1 else "?"
    return FirmwareError(verb, code, name, " ".join(args[2:]))
