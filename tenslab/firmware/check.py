"""The conformance suite: every clause of docs/protocol.md checked against a firmware on the wire.

    tenslab firmware check --port /dev/ttyACM0        # or socket://..., /dev/pts/N, sim://six-rod

It speaks only the wire (pyserial and the codec of tenslab.drivers; never tenslab.sim), so a
lab runs it against its own firmware as it is. Each check is named by its clause of the
protocol page and says what it saw. Safety: the only moves are small ones within a
channel's range, followed by HOLD; at the end the robot is held, telemetry is off and the
session ends with BYE. Latches: the suite clears only latches it raised itself, with the
conditional `CLEAR <latches> <estops>` of revision 2 and the count it saw (never the bare
CLEAR, which is a person's decision). A firmware found with ESTOP, WDOG or FAULT latched is
left so: the clauses that need motion or a clear are not run (the report says how to clear
and run again). A fresh boot's RESET alone is acknowledged, as every host session does.
"""

from __future__ import annotations

import dataclasses
import re
import sys
import time

from ..drivers import protocol
from ..drivers.codec import BadFrame, Decoder, Frame, crc16, encode
from ..drivers.ports import open_port

REPLY_TIMEOUT = 1.0  # s of wall clock per reply (a firmware behind a plant link is slower than the sim)
FLOOD_BYTES = 4000  # "$" bytes in the flood at most: 0.35 s at 115200 baud (0.38 s in simavr, which counts
# 11 bits a byte), a third of a 1 s watchdog
FLOOD_BYTES_PER_WD_S = 3000  # fewer for a shorter watchdog: the flood is silence to it
HOLD_REST_S = 0.5  # s a channel may take to come to rest after HOLD (a motor coasts; its loop settles)
WIRE_S_PER_BYTE = 11 / 115200  # the slowest wire the suite allows for: 115200 baud, counted as simavr does


class Fail(Exception):
    """A clause not met; the message is what was seen."""


class NotRun(Exception):
    """A clause the suite may not run on this robot as it was found (the message says why)."""


@dataclasses.dataclass
class Result:
    clause: str  # the section of docs/protocol.md
    name: str
    ok: bool | None  # None: not run
    seen: str
    seconds: float = 0.0


class Wire:
    """Raw frames over a pyserial port: send bytes, wait for the reply with an id, keep the rest."""

    def __init__(self, port):
        self.port = port
        self.decoder = Decoder()
        self.items: list = []  # frames and damaged frames received, not yet consumed
        self.events: list[tuple[float, Frame]] = []  # id-0 frames (TEL, EV, ER BADFRAME), with arrival time
        self.damaged: list[BadFrame] = []  # frames from the firmware our decoder rejected
        self.last_tx = time.monotonic()
        self.timeout = REPLY_TIMEOUT  # shortened below the watchdog time once HELLO tells it
        self._id = 0

    def next_id(self) -> int:
        self._id = self._id % protocol.MAX_ID + 1
        return self._id

    def send(self, data: bytes) -> None:
        self.port.write(data)
        self.last_tx = time.monotonic()

    def pump(self, wait: float) -> None:
        """Read what arrives within `wait` s (at least one read)."""
        end = time.monotonic() + wait
        while True:
            data = self.port.read(4096)
            for item in self.decoder.feed(data):
                if isinstance(item, BadFrame):
                    self.damaged.append(item)
                elif item.id == protocol.UNSOLICITED_ID:
                    self.events.append((time.monotonic(), item))
                else:
                    self.items.append(item)
            if time.monotonic() >= end:
                return

    def reply(self, frame_id: int, timeout: float | None = None) -> Frame | None:
        end = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            for i, item in enumerate(self.items):
                if item.id == frame_id:
                    return self.items.pop(i)
            if time.monotonic() >= end:
                return None
            self.pump(0.0)

    def request(self, verb: str, *args, frame_id: int | None = None, timeout: float | None = None) -> Frame | None:
        frame_id = self.next_id() if frame_id is None else frame_id
        self.send(encode(frame_id, verb, *args))
        return self.reply(frame_id, timeout)

    def raw(self, data: bytes, frame_id: int, timeout: float | None = None) -> Frame | None:
        self.send(data)
        return self.reply(frame_id, timeout)

    def badframes(self, since: int) -> list[Frame]:
        """The BADFRAME reports among the events from index `since` on."""
        return [f for _, f in self.events[since:] if f.verb == "ER" and f.args[:1] == (str(int(protocol.Err.BADFRAME)),)]


def raw_frame(frame_id, body_after_id: str, *, crc: str | None = None, eol: bytes = b"\n") -> bytes:
    """A frame's bytes built by hand (encode refuses what a check must send: bad CRCs, long lines)."""
    body = f"{frame_id} {body_after_id}".encode("latin-1")
    crc = f"{crc16(body):04X}" if crc is None else crc
    return b"$" + body + b"*" + crc.encode("ascii") + eol


def describe(frame: Frame | None) -> str:
    return "no reply" if frame is None else f"'{frame}'"


def is_ok(frame: Frame | None) -> bool:
    return frame is not None and frame.verb == "OK"


def error_code(frame: Frame | None) -> int | None:
    if frame is None or frame.verb != "ER" or not frame.args or not frame.args[0].isdigit():
        return None
    return int(frame.args[0])


def fields(frame: Frame) -> dict:
    return protocol.split_fields(frame.args)[1]


class Suite:
    """One run of the checks against one port. `run()` returns the results."""

    def __init__(self, port, progress=None):
        self.wire = Wire(port)
        self.progress = progress or (lambda result: None)
        self.results: list[Result] = []
        self.hello: dict = {}
        self.channels: list[dict] = []
        self.found: dict = {}  # STAT as the suite found it
        self.may_move = False  # released (or a fresh boot's RESET) and revision 2: motion and latch clauses run
        self.why_not = ""
        self.estops = 0  # STAT estops as the suite accounts for it: as found, plus the stops it sent itself

    # -- helpers -------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.channels)

    @property
    def timescale(self) -> float:
        return float(self.hello.get("ts", 1))

    @property
    def watchdog_s(self) -> float:
        """The watchdog time in wall-clock seconds."""
        return int(self.hello["wd"]) / 1000.0 / self.timescale

    def ask(self, verb: str, *args) -> Frame:
        reply = self.wire.request(verb, *args)
        if reply is None:
            raise Fail(f"no reply to {verb} {' '.join(args)}".strip())
        return reply

    def stat(self) -> dict:
        """STAT's fields; a Fail unless it carries every field the clauses read (a firmware that
        leaves one out fails each clause that needs it, by name, instead of stopping the suite)."""
        reply = self.ask("STAT")
        if not is_ok(reply):
            raise Fail(f"STAT answered {describe(reply)}")
        status = fields(reply)
        missing = [k for k in STAT_FIELDS if k not in status]
        if missing:
            raise Fail(f"STAT lacks {', '.join(k + '=' for k in missing)}: {describe(reply)}")
        return status

    def latches(self) -> set[str]:
        latch = self.stat()["latch"]
        return set() if latch == protocol.NO_VALUE else set(latch.split(","))

    def expect_error(self, reply, code: protocol.Err, what: str) -> str:
        if error_code(reply) != int(code):
            raise Fail(f"{what}: expected ER {int(code)} {code.name}, got {describe(reply)}")
        return f"{what}: {describe(reply)}"

    def clear_own(self, names: set[str]) -> Frame:
        """The conditional clear of latches this suite raised, with the count of stops it accounts
        for (never a fresh read: a stop from elsewhere since makes the clear STALE, so it stays)."""
        return self.ask("CLEAR", ",".join(sorted(names)), str(self.estops))

    def release(self) -> None:
        """Clear what this suite latched (ESTOP, WDOG) so the next clause starts released. A FAULT
        (a real stall) or a stop the suite did not count is left latched, and nothing moves again."""
        latched = self.latches()
        if not latched:
            return
        reply = self.clear_own(latched) if latched <= {"ESTOP", "WDOG"} else None
        if not is_ok(reply):
            self.may_move = False
            self.why_not = (f"latched {sorted(latched)} that the suite did not raise (it counted estops={self.estops}; "
                            f"{describe(reply)}): left latched; a person clears it (tenslab estop --port URL --clear)")
            raise Fail(self.why_not)

    def released(self) -> None:
        """release(), or this clause is not run: a latch the suite cannot clear stays."""
        try:
            self.release()
        except Fail as exc:
            raise NotRun(str(exc)) from None

    def wait_still(self, timeout: float = 10.0) -> dict:
        """Poll STAT until nothing moves."""
        end = time.monotonic() + timeout
        while True:
            status = self.stat()
            if status["mv"] == "0" or time.monotonic() > end:
                return status
            time.sleep(0.05)

    def quiet(self, seconds: float) -> None:
        """Send nothing for `seconds`, collecting what the firmware sends."""
        self.wire.pump(seconds)

    def idle(self, seconds: float) -> None:
        """Wait `seconds` feeding the watchdog (PING every wd/4, as a host does), collecting frames."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ask("PING")
            self.wire.pump(min(self.watchdog_s / 4, max(end - time.monotonic(), 0.0)))

    # -- running -------------------------------------------------------------------------
    def run(self) -> list[Result]:
        for section, name, needs, check in CHECKS:
            self.one(section, name, needs, check)
            if not self.hello:
                break  # nothing else can be checked without a handshake
        self.finish()
        return self.results

    def one(self, clause: str, name: str, needs: str, check) -> None:
        start = time.monotonic()
        try:
            if needs in ("motion", "boot") and not self.may_move:
                raise NotRun(self.why_not)
            if needs == "motion":
                self.released()  # each clause starts released (the one before leaves its own latches)
            ok, seen = True, check(self)
        except Fail as exc:
            ok, seen = False, str(exc)
        except NotRun as exc:
            ok, seen = None, str(exc)
        except (OSError, ValueError, KeyError, IndexError) as exc:  # the port failed, or a reply could not be parsed
            ok, seen = False, f"{type(exc).__name__}: {exc}"
        result = Result(clause, name, ok, seen, time.monotonic() - start)
        self.results.append(result)
        self.progress(result)

    def finish(self) -> None:
        """Leave the robot held, quiet, and as latched as it was found; end the session (BYE)."""
        try:
            if self.may_move:
                self.release()  # the suite's own last latches (conditional: a stop from elsewhere stays)
        except (Fail, OSError):
            pass
        try:
            self.wire.request("HOLD")
            self.wire.request("TELEM", "0")
            self.wire.request("BYE")
        except OSError:
            pass


def check_port(url: str, progress=None) -> list[Result]:
    port = open_port(url, timeout=0.01)
    try:
        time.sleep(0.05)
        port.reset_input_buffer()  # bytes from before this session (a boot event) are not replies
        return Suite(port, progress).run()
    finally:
        port.close()


def print_progress(result: Result) -> None:
    mark = {True: "pass", False: "FAIL", None: "skip"}[result.ok]
    print(f"[{mark}] {result.clause}: {result.name} ({result.seconds:.2f} s): {result.seen}", file=sys.stderr, flush=True)


def summary(results: list[Result], seconds: float) -> str:
    passed = sum(r.ok is True for r in results)
    failed = [r for r in results if r.ok is False]
    skipped = sum(r.ok is None for r in results)
    text = f"{passed} passed, {len(failed)} failed, {skipped} not run, in {seconds:.1f} s"
    if failed:
        text += "; failed: " + "; ".join(f"{r.clause}: {r.name}" for r in failed)
    return text


# -- the clauses, in the order they run (each returns what it saw, or raises Fail / NotRun) --
CHECKS: list = []  # (clause, name, needs, function)
STAT_FIELDS = ("t", "st", "latch", "mv", "flt", "boot", "bad", "estops")  # docs/protocol.md, Status: STAT
_INT = re.compile(r"-?[0-9]+\Z")


def clause(section: str, name: str, needs: str = ""):
    """Register a check under its clause of docs/protocol.md; needs="motion": it moves or
    latches, so it runs only on a robot found released (or freshly booted) of revision 2."""
    def register(function):
        CHECKS.append((section, name, needs, function))
        return function
    return register


@clause("Handshake", "HELLO: proto=1, ch, wd, wdmode, maxlen=512, replies with a valid CRC")
def _hello(s: Suite) -> str:
    reply = s.wire.request("HELLO")
    if reply is None:
        damaged = ", ".join(sorted({d.reason for d in s.wire.damaged})) or "nothing"
        raise Fail(f"no valid reply to HELLO (damaged frames received: {damaged})")
    if not is_ok(reply):
        raise Fail(f"HELLO answered {describe(reply)}")
    hello = fields(reply)
    problems = [f"{key}={hello.get(key)}" for key, good in [
        ("proto", hello.get("proto") == "1"),
        ("ch", hello.get("ch", "").isdigit() and 1 <= int(hello["ch"]) <= protocol.MAX_CHANNELS),
        ("wd", hello.get("wd", "").isdigit() and int(hello["wd"]) > 0),
        ("wdmode", hello.get("wdmode") in ("hold", "release")),
        ("maxlen", hello.get("maxlen") == str(protocol.MAX_FRAME)),
        ("boot", "boot" in hello), ("robot", "robot" in hello)] if not good]
    if problems:
        raise Fail(f"HELLO fields wrong or missing: {' '.join(problems)} in {describe(reply)}")
    s.hello = hello
    # a missing reply must not let the watchdog trip under the next clauses (their silence is the check's)
    s.wire.timeout = min(REPLY_TIMEOUT, s.watchdog_s / 3)
    return describe(reply)


@clause("Handshake", "HELLO says rev=2 (conditional CLEAR, reply cache)")
def _revision(s: Suite) -> str:
    status = s.found = s.stat()
    latched = set() if status["latch"] == protocol.NO_VALUE else set(status["latch"].split(","))
    if s.hello.get("rev") != "2":
        s.why_not = ("firmware of revision 1 (no conditional CLEAR): the suite never clears a latch "
                     "without it, so it does not latch or move")
        raise Fail(f"rev={s.hello.get('rev', '(absent: 1)')}")
    if latched - {"RESET"}:
        s.why_not = (f"found latched {status['latch']} (estops={status['estops']}): the suite never clears a latch "
                     "it did not raise; a person clears it (tenslab estop --port URL --clear), then run again")
    else:
        s.may_move = True
    s.estops = int(status["estops"])
    return f"rev=2; found st={status['st']} latch={status['latch']} estops={status['estops']}"


@clause("Handshake", "CHAN of every channel: kind, unit, min < max, speed > 0; CHAN <ch> is 5 CHANNEL")
def _chan(s: Suite) -> str:
    s.channels = []
    for i in range(int(s.hello["ch"])):
        reply = s.ask("CHAN", str(i))
        info = fields(reply) if is_ok(reply) else {}
        unit = {"lin": "um", "spool": "cnt"}.get(info.get("kind"))
        numbers = all(_INT.match(info.get(k, "")) for k in ("min", "max", "speed"))
        if not (unit and info.get("unit") == unit and numbers and int(info["min"]) < int(info["max"])
                and int(info["speed"]) > 0 and info.get("ch") == str(i)):
            raise Fail(f"CHAN {i}: {describe(reply)}")
        s.channels.append(info)
    return s.expect_error(s.ask("CHAN", str(s.n)), protocol.Err.CHANNEL, f"{s.n} channels; CHAN {s.n}")


@clause("Frames", "a wrong checksum is rejected (BADFRAME crc) and not answered")
def _crc(s: Suite) -> str:
    return _rejected(s, lambda i: raw_frame(i, "PING", crc="0000" if crc16(f"{i} PING".encode()) else "0001"), "crc")


def _rejected(s: Suite, make, reason: str, frame_id: int | None = None) -> str:
    """A damaged frame gets `$0 ER 1 BADFRAME <reason>`, no reply with its id, and STAT bad counts it."""
    bad = int(s.stat()["bad"])
    since = len(s.wire.events)
    i = s.wire.next_id() if frame_id is None else frame_id
    answered = s.wire.raw(make(i), i)
    reports = [str(f) for f in s.wire.badframes(since)]
    counted = int(s.stat()["bad"]) - bad
    if answered is not None or not any(f" BADFRAME {reason}" in r for r in reports) or counted < 1:
        raise Fail(f"reply {describe(answered)}, reports {reports or 'none'}, bad +{counted}")
    return f"{reports[0]!r}, bad +{counted}"


@clause("Frames", "the checksum in lower case, and CR or CRLF line ends, are accepted; blank lines ignored")
def _line_ends(s: Suite) -> str:
    seen = []
    for how, make in [("lower-case", lambda i: raw_frame(i, "PING", crc=f"{crc16(f'{i} PING'.encode()):04x}")),
                      ("CR", lambda i: raw_frame(i, "PING", eol=b"\r")),
                      ("CRLF", lambda i: b"\n\r\n" + raw_frame(i, "PING", eol=b"\r\n"))]:
        i = s.wire.next_id()
        since = len(s.wire.events)
        reply = s.wire.raw(make(i), i)
        if not is_ok(reply) or s.wire.badframes(since):
            raise Fail(f"{how}: {describe(reply)}, reports {[str(f) for f in s.wire.badframes(since)]}")
        seen.append(how)
    return "accepted: " + ", ".join(seen)


@clause("Frames", "ids: 0 from the host is 2 SYNTAX; leading zeros and 65536 are rejected")
def _ids(s: Suite) -> str:
    since = len(s.wire.events)
    s.wire.send(encode(0, "PING"))
    s.wire.pump(0.1)
    s.ask("PING")  # (answered after the id-0 frame: the firmware replies in order)
    replies = [f for _, f in s.wire.events[since:] if error_code(f) == int(protocol.Err.SYNTAX)]
    if not replies:
        raise Fail(f"id 0: expected $0 ER 2 SYNTAX, got {[str(f) for _, f in s.wire.events[since:]] or 'nothing'}")
    seen = f"id 0: '{replies[0]}'"
    seen += "; " + _rejected(s, lambda i: raw_frame("01", "PING"), "syntax", frame_id=1)
    seen += "; " + _rejected(s, lambda i: raw_frame("65536", "PING"), "syntax", frame_id=65535)
    return seen


@clause("Frames", "a byte outside 0x20-0x7E is rejected (BADFRAME charset)")
def _charset(s: Suite) -> str:
    return _rejected(s, lambda i: raw_frame(i, "PING \x01"), "charset")


@clause("Frames", "a '$' interrupts an unfinished frame (BADFRAME interrupted); the new frame is answered")
def _interrupted(s: Suite) -> str:
    since = len(s.wire.events)
    i = s.wire.next_id()
    reply = s.wire.raw(b"$9 PI" + raw_frame(i, "PING"), i)
    reports = [str(f) for f in s.wire.badframes(since)]
    if not is_ok(reply) or not any("BADFRAME interrupted" in r for r in reports):
        raise Fail(f"reply {describe(reply)}, reports {reports or 'none'}")
    return f"{reports[0]!r}, then {describe(reply)}"


@clause("Frames", "bytes outside a frame are skipped and reported (BADFRAME garbage)")
def _garbage(s: Suite) -> str:
    return _rejected(s, lambda i: b"hello robot\n", "garbage")


@clause("Frames", "a malformed '*CRC' is rejected (BADFRAME checksum-format)")
def _checksum_format(s: Suite) -> str:
    return _rejected(s, lambda i: raw_frame(i, "PING", crc="12G4"), "checksum-format")


@clause("Typing by hand", "a frame without '*CRC' other than ESTOP is rejected (BADFRAME no-checksum)")
def _no_checksum(s: Suite) -> str:
    return _rejected(s, lambda i: f"${i} PING\n".encode(), "no-checksum")


@clause("Frames", "a 512-byte line is taken; a 513-byte one is rejected (BADFRAME too-long), never acted on")
def _length(s: Suite) -> str:
    def line(i, total):
        head = f"{i} PING "
        return raw_frame(i, "PING " + "a" * (total - len(head) - 7))  # "$" + body + "*XXXX\n"
    i = s.wire.next_id()
    taken = s.wire.raw(line(i, protocol.MAX_FRAME), i)
    if error_code(taken) != int(protocol.Err.SYNTAX):
        raise Fail(f"512 bytes: expected ER 2 SYNTAX (PING with an argument), got {describe(taken)}")
    return f"512 bytes: {str(taken)[:24]}...; 513 bytes: " + _rejected(s, lambda j: line(j, protocol.MAX_FRAME + 1), "too-long")


@clause("Frames", "a flood of junk is answered by a rate-limited trickle, every frame counted, suppressed=<n> said")
def _flood(s: Suite) -> str:
    size = max(500, min(FLOOD_BYTES, int(FLOOD_BYTES_PER_WD_S * s.watchdog_s)))
    bad = int(s.stat()["bad"])
    since = len(s.wire.events)
    start = time.monotonic()
    s.wire.send(b"$" * size + b"\n")
    # answered after the flood (the firmware handles bytes in order): on a real wire that is
    # after the flood's own wire time, which the host's write() does not wait for
    reply = s.wire.request("STAT", timeout=s.wire.timeout + size * WIRE_S_PER_BYTE)
    if not is_ok(reply):
        raise Fail(f"STAT after the flood answered {describe(reply)}")
    status = fields(reply)
    s.wire.pump(0.05)  # the last reports
    elapsed = time.monotonic() - start
    reports = len(s.wire.badframes(since))
    counted = int(status["bad"]) - bad
    s.idle(0.2)  # a gap: tokens come back
    after = len(s.wire.events)
    _rejected(s, lambda i: raw_frame(i, "PING", crc="0000" if crc16(f"{i} PING".encode()) else "0001"), "crc")
    said = [str(f) for f in s.wire.badframes(after) if any(a.startswith("suppressed=") for a in f.args)]
    limit = protocol.BAD_FRAME_REPLIES_PER_S * (1 + elapsed) + 5  # a full bucket, then the rate
    seen = f"{size} '$' in {elapsed:.2f} s: {reports} reports, bad +{counted}, then {said[:1] or 'no suppressed='}"
    if not (1 <= reports <= limit and counted >= size * 0.99 and said):
        raise Fail(seen + f" (allowed at most {limit:.0f} reports, every frame counted)")
    return seen


@clause("Requests and replies", "a read sent twice with the same id is answered twice")
def _repeated_read(s: Suite) -> str:
    i = s.wire.next_id()
    first, second = s.wire.request("STAT", frame_id=i), s.wire.request("STAT", frame_id=i)
    if not (is_ok(first) and is_ok(second)):
        raise Fail(f"{describe(first)}, then {describe(second)}")
    return "both answered"


@clause("Commands", "every verb with the wrong argument count is 2 SYNTAX; an unknown verb 3 UNKNOWN")
def _syntax(s: Suite) -> str:
    wrong = [("HELLO", "x"), ("CHAN",), ("CHAN", "x"), ("SET", "0"), ("SETALL", *["1"] * (s.n - 1)), ("HOLD", "x"),
             ("POS", "x"), ("LEN", "x"), ("CUR", "x"), ("STAT", "x"), ("PING", "now"), ("TELEM",), ("TELEM", "fast"),
             ("BYE", "x")]
    if s.may_move:  # (a firmware that got these wrong could clear a stop: never on a robot found stopped)
        wrong += [("CLEAR", "ESTOP"), ("CLEAR", "NOPE", "0"), ("CLEAR", "ESTOP", "x"), ("CLEAR", "ESTOP", "-1"),
                  ("CLEAR", "ESTOP", str(protocol.MAX_COUNT + 1))]
    if s.hello.get("imu") == "1":
        wrong.append(("IMU", "x"))
    for verb, *args in wrong:
        reply = s.ask(verb, *args)
        if error_code(reply) != int(protocol.Err.SYNTAX):
            raise Fail(f"{' '.join([verb, *args])[:40]}: {describe(reply)}")
    s.expect_error(s.ask("FROB"), protocol.Err.UNKNOWN, "FROB")
    return f"{len(wrong)} malformed requests: 2 SYNTAX each; FROB: 3 UNKNOWN"


@clause("Readings: POS, LEN, CUR", "POS, LEN, CUR (and IMU): t= and one value per channel")
def _readings(s: Suite) -> str:
    seen = []
    for verb, count, allowed in [("POS", s.n, _INT), ("LEN", s.n, re.compile(r"(-?[0-9]+|-)\Z")),
                                 ("CUR", s.n, _INT)] + ([("IMU", 7, _INT)] if s.hello.get("imu") == "1" else []):
        reply = s.ask(verb)
        values, named = protocol.split_fields(reply.args) if is_ok(reply) else ([], {})
        if not (is_ok(reply) and _INT.match(named.get("t", "")) and len(values) == count
                and all(allowed.match(v) for v in values)):
            raise Fail(f"{verb}: {describe(reply)}")
        if verb == "POS":
            outside = [i for i, v in enumerate(values) if not int(s.channels[i]["min"]) <= int(v) <= int(s.channels[i]["max"])]
            if outside:
                raise Fail(f"POS: channels {outside} outside their min..max: {describe(reply)}")
        if verb == "IMU":
            norm = sum(int(v) ** 2 for v in values[:4]) ** 0.5 / protocol.QUATERNION_SCALE
            if abs(norm - 1) > 0.01:
                raise Fail(f"IMU: quaternion norm {norm:.4f}: {describe(reply)}")
        seen.append(verb)
    return ", ".join(seen) + " well formed"


@clause("Status: STAT", "STAT: st, latch, mv, flt, boot, bad, estops")
def _stat(s: Suite) -> str:
    status = s.stat()
    missing = [k for k in STAT_FIELDS if k not in status]
    if missing or status["st"] not in ("ESTOP", "WDOG", "FAULT", "RESET", "MOVING", "READY"):
        raise Fail(f"missing {missing} or st={status.get('st')}")
    return " ".join(f"{k}={status[k]}" for k in ("st", "latch", "boot", "estops"))


@clause("Unsolicited frames (id 0)", "TELEM 50 sends TEL every 50 ms; TELEM 0 stops it; TELEM 10 is 4 RANGE")
def _telemetry(s: Suite) -> str:
    s.expect_error(s.ask("TELEM", "10"), protocol.Err.RANGE, "TELEM 10")
    s.expect_error(s.ask("TELEM", "60001"), protocol.Err.RANGE, "TELEM 60001")
    since = len(s.wire.events)
    if not is_ok(s.ask("TELEM", "50")):
        raise Fail("TELEM 50 refused")
    s.idle(0.5 / s.timescale)
    if not is_ok(s.ask("TELEM", "0")):
        raise Fail("TELEM 0 refused")
    tel = [f for _, f in s.wire.events[since:] if f.verb == "TEL"]
    s.idle(0.2)
    late = [f for _, f in s.wire.events[since:] if f.verb == "TEL"][len(tel):]
    good = [f for f in tel if len(protocol.split_fields(f.args)[0]) == s.n and "st" in fields(f)]
    if not 5 <= len(good) <= 12 or late:
        raise Fail(f"{len(good)} well-formed TEL of {len(tel)} in 0.5 s (expected about 10), {len(late)} after TELEM 0")
    return f"{len(good)} TEL in 0.5 s, none after TELEM 0"


@clause("Latches, emergency stop, CLEAR", "a fresh boot's RESET is cleared by the conditional CLEAR", needs="boot")
def _reset(s: Suite) -> str:
    latched = s.latches()
    if not latched:
        return "found released: nothing to acknowledge"
    if latched != {"RESET"}:
        s.may_move = False
        s.why_not = f"latched {sorted(latched)} before any motion clause: left latched; a person clears it"
        raise Fail(f"latched {sorted(latched)} before any motion clause (only RESET was expected)")
    reply = s.clear_own({"RESET"})
    if not (is_ok(reply) and fields(reply).get("latch") == protocol.NO_VALUE):
        raise Fail(f"CLEAR RESET <estops>: {describe(reply)}")
    return describe(reply)


@clause("Motion: SET, SETALL, HOLD", "out of range is 4 RANGE (SETALL all-or-nothing); no channel is 5 CHANNEL",
        needs="motion")
def _ranges(s: Suite) -> str:
    if s.wait_still()["mv"] != "0":  # (found moving to a target of an earlier session: let it arrive)
        raise Fail("still moving 10 s after the check began")
    top = int(s.channels[0]["max"])
    seen = s.expect_error(s.ask("SET", "0", str(top + 1)), protocol.Err.RANGE, "SET 0 max+1")
    positions = _positions(s)
    bad = [str(p) for p in positions]
    bad[-1] = str(int(s.channels[-1]["min"]) - 1)
    s.expect_error(s.ask("SETALL", *bad), protocol.Err.RANGE, "SETALL, last below min")
    s.expect_error(s.ask("SET", str(s.n), str(top)), protocol.Err.CHANNEL, f"SET {s.n}")
    s.expect_error(s.ask("SET", "0", "12x"), protocol.Err.SYNTAX, "SET 0 12x")
    if s.stat()["mv"] != "0":
        raise Fail("a refused SET or SETALL moved the robot")
    return seen + "; SETALL, SET of no channel, SET 0 12x refused; nothing moved"


def _positions(s: Suite) -> list[int]:
    reply = s.ask("POS")
    return [int(v) for v in protocol.split_fields(reply.args)[0]]


@clause("Motion: SET, SETALL, HOLD", "a small SET moves channel 0 there; SETALL of where it is; HOLD", needs="motion")
def _move(s: Suite) -> str:
    info = s.channels[0]
    lo, hi = int(info["min"]), int(info["max"])
    here = _positions(s)[0]
    step = max(1, (hi - lo) // 100)  # 1 % of the range, towards the middle
    target = here + step if here < (lo + hi) / 2 else here - step
    if not is_ok(s.ask("SET", "0", str(target))):
        raise Fail(f"SET 0 {target} refused")
    status = s.wait_still(5.0 + 2 * step / int(info["speed"]) / s.timescale)
    reached = _positions(s)[0]
    tolerance = max(2 * step // 10, 3)
    if status["mv"] != "0" or abs(reached - target) > tolerance:
        raise Fail(f"SET 0 {target}: at {reached}, mv={status['mv']}")
    if not is_ok(s.ask("SETALL", *map(str, _positions(s)))) or not is_ok(s.ask("HOLD")):
        raise Fail("SETALL of the present positions or HOLD refused")
    return f"channel 0 {here} -> {reached} (target {target}); SETALL, HOLD OK"


@clause("Motion: SET, SETALL, HOLD", "HOLD stops a moving channel where it is", needs="motion")
def _hold(s: Suite) -> str:
    info = s.channels[0]
    lo, hi = int(info["min"]), int(info["max"])
    here = _positions(s)[0]
    step = max(1, (hi - lo) // 20)  # 5 %: a move that takes a while at the channel's speed ...
    target = here + step if here < (lo + hi) / 2 else here - step
    s.ask("SET", "0", str(target))
    s.wire.pump(0.05 / s.timescale)  # ... stopped soon after it began
    held = s.ask("HOLD")
    # a real motor coasts a little after HOLD (and its loop may bring it back to where HOLD
    # found it): it must come to rest within HOLD_REST_S, short of the target, and stay there
    status = s.wait_still(HOLD_REST_S / s.timescale)
    stopped = _positions(s)[0]
    s.quiet(0.1 / s.timescale)
    later = _positions(s)[0]
    s.ask("SET", "0", str(here))  # back to where it was
    back = s.wait_still()
    s.ask("HOLD")
    short = abs(target - stopped) > step // 20  # it did not carry on to the target
    stays = abs(later - stopped) <= step // 10
    if not is_ok(held) or status["mv"] != "0" or not short or not stays or back["mv"] != "0":
        raise Fail(f"SET 0 {target} from {here}, HOLD after 50 ms: {describe(held)}, mv={status['mv']} "
                   f"at {stopped}, 0.1 s later at {later}")
    return f"SET 0 {here} -> {target}, HOLD after 50 ms: mv=0 at {stopped} (0.1 s later {later}); back at {here}"


@clause("Latches, emergency stop, CLEAR", "ESTOP latches, counts once, refuses SET with 6 ESTOP; reads and HOLD work",
        needs="motion")
def _estop(s: Suite) -> str:
    before = int(s.stat()["estops"])
    if not is_ok(s.ask("ESTOP")):
        raise Fail("ESTOP refused")
    s.estops += 1
    status = s.stat()
    refused = s.ask("SET", "0", s.channels[0]["min"])
    works = all(is_ok(s.ask(v)) for v in ("HOLD", "POS", "PING"))
    if not ("ESTOP" in status["latch"] and status["st"] == "ESTOP" and int(status["estops"]) == before + 1 and works):
        raise Fail(f"after ESTOP: st={status['st']} latch={status['latch']} estops {before} -> {status['estops']}")
    seen = s.expect_error(refused, protocol.Err.ESTOP, "SET while latched")
    return f"estops {before} -> {status['estops']}; {seen}"


@clause("Reply cache", "a retried ESTOP (same id, same body) is answered again and counted once", needs="motion")
def _estop_retry(s: Suite) -> str:
    before = int(s.stat()["estops"])
    i = s.wire.next_id()
    first, second = s.wire.request("ESTOP", frame_id=i), s.wire.request("ESTOP", frame_id=i)
    s.estops += 1  # one stop, sent twice
    after = int(s.stat()["estops"])
    if not (is_ok(first) and is_ok(second) and after == before + 1):
        raise Fail(f"{describe(first)}, {describe(second)}; estops {before} -> {after} (expected +1)")
    return f"two OK, estops {before} -> {after}"


@clause("Typing by hand", "'$<id> estop  now please' without checksum stops: OK ignored=2, latched, counted each time",
        needs="motion")
def _typed_estop(s: Suite) -> str:
    before = int(s.stat()["estops"])
    i = s.wire.next_id()
    first = s.wire.raw(f"${i} estop  now please\n".encode(), i)
    second = s.wire.raw(f"${i} estop  now please\r\n".encode(), i)  # typed again: a new stop, never the cache
    s.estops += 2
    status = s.stat()
    ignored = [fields(r).get("ignored") for r in (first, second) if is_ok(r)]
    if ignored != ["2", "2"] or "ESTOP" not in status["latch"] or int(status["estops"]) != before + 2:
        raise Fail(f"{describe(first)}, {describe(second)}; latch={status['latch']} estops {before} -> {status['estops']}")
    return f"{describe(first)} twice; estops {before} -> {status['estops']}"


@clause("Latches, emergency stop, CLEAR", "conditional CLEAR with a stale count is 12 STALE and clears nothing",
        needs="motion")
def _stale(s: Suite) -> str:
    if not is_ok(s.ask("ESTOP")):
        raise Fail("ESTOP refused")
    s.estops += 1
    count = int(s.stat()["estops"])
    reply = s.ask("CLEAR", "ESTOP", str(s.estops - 1))
    still = s.latches()
    seen = s.expect_error(reply, protocol.Err.STALE, f"CLEAR ESTOP {s.estops - 1} (STAT estops={count})")
    if "ESTOP" not in still or f"estops={count}" not in reply.args:
        raise Fail(f"{seen}; latched after it: {sorted(still)}")
    return seen


@clause("Reply cache", "a successful CLEAR empties the cache: the same ESTOP frame after it stops again",
        needs="motion")
def _cache_cleared(s: Suite) -> str:
    i = s.wire.next_id()
    before = int(s.stat()["estops"])
    s.wire.request("ESTOP", frame_id=i)
    s.estops += 1
    s.release()
    again = s.wire.request("ESTOP", frame_id=i)
    s.estops += 1
    status = s.stat()
    if not is_ok(again) or "ESTOP" not in status["latch"] or int(status["estops"]) != before + 2:
        raise Fail(f"after CLEAR the same ESTOP frame: {describe(again)}, latch={status['latch']}, "
                   f"estops {before} -> {status['estops']} (expected +2)")
    return f"latched again, estops {before} -> {status['estops']}"


@clause("Heartbeat and watchdog", "PING every wd/4 keeps the watchdog quiet", needs="motion")
def _heartbeat(s: Suite) -> str:
    since = len(s.wire.events)
    s.idle(1.5 * s.watchdog_s)
    tripped = [str(f) for _, f in s.wire.events[since:] if f.verb == "EV" and f.args[:1] == ("WDOG",)]
    if tripped or "WDOG" in s.latches():
        raise Fail(f"tripped while fed: {tripped}")
    return f"{1.5 * s.watchdog_s:.2f} s of PING every {s.watchdog_s / 4:.2f} s: no trip"


@clause("Heartbeat and watchdog", "silence trips it at wd: EV WDOG, WDOG latched, SET is 7 WDOG; clears by name",
        needs="motion")
def _watchdog(s: Suite) -> str:
    wd = s.watchdog_s
    since = len(s.wire.events)
    start = s.wire.last_tx
    while time.monotonic() < start + 2 * wd + 0.5:
        s.wire.pump(0.01)
        if any(f.verb == "EV" and f.args[:1] == ("WDOG",) for _, f in s.wire.events[since:]):
            break
    trips = [(at, f) for at, f in s.wire.events[since:] if f.verb == "EV" and f.args[:1] == ("WDOG",)]
    if not trips:
        raise Fail(f"no EV WDOG within {2 * wd + 0.5:.2f} s of silence (wd {wd:.2f} s)")
    after = trips[0][0] - start
    event = str(trips[0][1])
    refused = s.ask("SET", "0", s.channels[0]["min"])
    latched = s.latches()
    s.ask("ESTOP")  # two latches: a clear by name takes only the one it names
    s.estops += 1
    partial = s.clear_own({"WDOG"})
    left = fields(partial).get("latch") if is_ok(partial) else None
    late = max(0.1 * wd, 0.05)  # a control period and the line's delay
    if not (0.95 * wd <= after <= wd + late) or "WDOG" not in latched or left != "ESTOP":
        raise Fail(f"{event} after {after:.3f} s of silence (wd {wd:.3f} s, allowed {0.95 * wd:.3f}..{wd + late:.3f}); "
                   f"latched {sorted(latched)}; CLEAR WDOG left latch={left}")
    return (f"{event} after {after:.3f} s (wd {wd:.3f} s); "
            + s.expect_error(refused, protocol.Err.WDOG, "SET") + f"; CLEAR WDOG left latch={left}")


@clause("Heartbeat and watchdog", "BYE disarms the watchdog until the next valid frame", needs="motion")
def _bye(s: Suite) -> str:
    if not is_ok(s.ask("BYE")):
        raise Fail("BYE refused")
    since = len(s.wire.events)
    s.quiet(1.5 * s.watchdog_s)
    tripped = [str(f) for _, f in s.wire.events[since:] if f.verb == "EV"]
    latched = s.latches()  # (a valid frame: armed again from here)
    if tripped or "WDOG" in latched:
        raise Fail(f"after BYE and {1.5 * s.watchdog_s:.2f} s of silence: {tripped}, latched {sorted(latched)}")
    return f"{1.5 * s.watchdog_s:.2f} s of silence after BYE: no trip"
