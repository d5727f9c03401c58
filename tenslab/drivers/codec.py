"""Framing of wire protocol v1: pure functions between bytes and frames (docs/protocol.md).

A frame is one line of printable ASCII::

    $<id> <VERB> <arg>...*<CRC>\\n

with the CRC-16/CCITT-FALSE of the body (the bytes between "$" and "*") as four hex digits.
`split` cuts a byte stream into frames, frames it had to reject (`BadFrame`, with the
reason) and the unfinished tail to keep for the next call; it never raises on any input and
never returns a frame whose checksum does not match. `Decoder` carries the tail between
calls for the link and the firmware.
"""

from __future__ import annotations

import binascii
import dataclasses
import re

from ..errors import InvalidValue
from .protocol import MAX_FRAME, MAX_ID

_END = re.compile(rb"[\r\n$]")  # a frame ends at an end-of-line; a "$" restarts it
_VERB = re.compile(r"[A-Z][A-Z0-9]{0,7}\Z")
_ID = re.compile(r"(0|[1-9][0-9]{0,4})\Z")
_HEX4 = re.compile(rb"[0-9A-Fa-f]{4}\Z")
_BODY_BYTES = frozenset(range(0x20, 0x7F)) - {ord("$"), ord("*")}
_ARG_BYTES = _BODY_BYTES - {ord(" ")}
_EOL = b"\n"


class FrameError(InvalidValue):
    """A line that is not a valid frame, or fields that cannot make one; `reason` is a short
    machine-readable word."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclasses.dataclass(frozen=True)
class Frame:
    """A decoded frame. `checked` is False only for a frame accepted without its checksum."""

    id: int
    verb: str
    args: tuple[str, ...] = ()
    checked: bool = True

    def __str__(self) -> str:
        return " ".join([str(self.id), self.verb, *self.args])


@dataclasses.dataclass(frozen=True)
class BadFrame:
    """A frame start ("$") whose line was rejected: reason and (the start of) its bytes."""

    reason: str
    data: bytes


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, not reflected; crc16(b"123456789") == 0x29B1."""
    return binascii.crc_hqx(data, 0xFFFF)  # the standard library's C implementation of exactly this CRC


def encode(frame_id: int, verb: str, *args) -> bytes:
    """The bytes of one frame; FrameError (a ValueError) if a field cannot be sent (so nothing malformed goes out)."""
    if not (isinstance(frame_id, int) and 0 <= frame_id <= MAX_ID):
        raise FrameError("unsendable", f"frame id {frame_id!r} is not an integer in 0..{MAX_ID}")
    if not _VERB.match(verb):
        raise FrameError("unsendable", f"verb {verb!r} is not 1-8 capitals/digits starting with a capital")
    tokens = [str(frame_id), verb, *(str(a) for a in args)]
    for token in tokens[2:]:
        if not token or not token.isascii() or not set(token.encode()) <= _ARG_BYTES:
            raise FrameError("unsendable", f"argument {token!r} is empty or holds a space, '$', '*' or non-ASCII")
    body = " ".join(tokens).encode("ascii")
    line = b"$" + body + b"*" + f"{crc16(body):04X}".encode("ascii") + _EOL
    if len(line) > MAX_FRAME:
        raise FrameError("unsendable", f"frame of {len(line)} bytes is longer than the protocol's {MAX_FRAME}")
    return line


def decode(line: bytes, *, allow_unchecked: bool = False) -> Frame:
    """One frame from its line ("$" up to, not including, the end-of-line); FrameError if invalid.

    A checked frame must be canonical (single spaces), so its bytes are exactly `encode`'s.
    allow_unchecked: accept a line without "*CRC" (a person typing); such a frame is marked
    ``checked=False`` and the receiver decides what it may do (docs/protocol.md).
    """
    if not line.startswith(b"$"):
        raise FrameError("syntax", "a frame starts with '$'")
    if len(line) + len(_EOL) > MAX_FRAME:
        raise FrameError("too-long", f"{len(line) + 1} bytes > {MAX_FRAME}")
    star = line.rfind(b"*")
    if star < 0:
        if not allow_unchecked:
            raise FrameError("no-checksum")
        body, checked = line[1:], False
    else:
        body, crc_text, checked = line[1:star], line[star + 1:], True
        if not _HEX4.match(crc_text):
            raise FrameError("checksum-format", "'*' must be followed by 4 hex digits")
    if not set(body) <= _BODY_BYTES:
        raise FrameError("charset", "only printable ASCII without '$' and '*' in a frame")
    if checked and int(crc_text, 16) != crc16(body):
        raise FrameError("crc")
    text = body.decode("ascii")
    tokens = text.split(" ") if checked else text.split()
    if checked and "" in tokens:
        raise FrameError("syntax", "fields are separated by single spaces")
    if len(tokens) < 2:
        raise FrameError("syntax", "a frame needs an id and a verb")
    frame_id = tokens[0]
    verb = tokens[1] if checked else tokens[1].upper()
    if not _ID.match(frame_id) or int(frame_id) > MAX_ID:
        raise FrameError("syntax", f"id {frame_id!r} is not 0..{MAX_ID}")
    if not _VERB.match(verb):
        raise FrameError("syntax", f"verb {verb!r}")
    return Frame(int(frame_id), verb, tuple(tokens[2:]), checked)


def _skip(items: list, run: bytes) -> int:
    """Bytes outside any frame: a "garbage" BadFrame if there is more than ends of line; their count."""
    n = len(run) - run.count(b"\r") - run.count(b"\n")
    if n:
        items.append(BadFrame("garbage", run.strip(b"\r\n")[:64]))
    return n


def split(buffer: bytes, *, allow_unchecked: bool = False) -> tuple[list, bytes, int]:
    """Cut a byte stream into frames: (items, tail, garbage).

    items: `Frame`s and `BadFrame`s in stream order (a run of bytes outside any frame is one
    BadFrame "garbage", reported once its line has ended: most often a frame whose "$" was
    damaged); tail: an unfinished line to prepend to the next bytes; garbage: how many bytes
    outside any frame were skipped (ends of line not counted). An unfinished line is
    rejected as soon as it is known to be bad or too long.
    """
    items, garbage, i = [], 0, 0
    while True:
        start = buffer.find(b"$", i)
        if start < 0:
            rest = buffer[i:]
            done = max(rest.rfind(b"\n"), rest.rfind(b"\r")) + 1  # garbage waits for its end of line ...
            if len(rest) - done + len(_EOL) > MAX_FRAME:
                done = len(rest)  # ... unless it is too long to be a line
            return items, rest[done:], garbage + _skip(items, rest[:done])
        garbage += _skip(items, buffer[i:start])
        end = _END.search(buffer, start + 1)
        if end is None:
            star = buffer.find(b"*", start + 1)
            if star >= 0 and len(buffer) - star > 5:
                # a frame ends 4 hex digits after its "*": its end of line was damaged, reject it
                # (with the byte that should have ended it) now rather than wait for the next one
                items.append(BadFrame("checksum-format", buffer[start:star + 6][:64]))
                i = star + 6
                continue
            if len(buffer) - start + len(_EOL) > MAX_FRAME:
                items.append(BadFrame("too-long", buffer[start:start + 64]))
                return items, b"", garbage
            return items, buffer[start:], garbage
        stop = end.start()
        if buffer[stop] == ord("$"):
            items.append(BadFrame("interrupted", buffer[start:stop][:64]))
            i = stop
            continue
        try:
            items.append(decode(buffer[start:stop], allow_unchecked=allow_unchecked))
        except FrameError as exc:
            items.append(BadFrame(exc.reason, buffer[start:stop][:64]))
        i = stop + 1


class Decoder:
    """`split` over a stream: keeps the unfinished tail and counts what it skipped."""

    def __init__(self, *, allow_unchecked: bool = False):
        self.allow_unchecked = allow_unchecked
        self.tail = b""
        self.frames = 0
        self.bad_frames = 0
        self.garbage_bytes = 0

    def feed(self, data: bytes) -> list:
        items, self.tail, garbage = split(self.tail + data, allow_unchecked=self.allow_unchecked)
        self.garbage_bytes += garbage
        for item in items:
            if isinstance(item, Frame):
                self.frames += 1
            else:
                self.bad_frames += 1
        return items

    def reset(self) -> None:
        self.tail = b""
