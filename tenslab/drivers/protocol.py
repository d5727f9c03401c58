"""Wire protocol v1: the constants both ends share (docs/protocol.md is the specification).

The framing itself is in `codec.py`; this module holds what the frames mean: verbs, error
codes, which commands a host may retry, and the small value encodings (hex channel masks,
``key=value`` fields) used in replies.
"""

from __future__ import annotations

import enum

from ..errors import InvalidValue

PROTOCOL_VERSION = 1
# Revision 2 of v1 (compatible; HELLO says rev=2, absent = 1): the conditional CLEAR
# (`CLEAR <latches> <estops>`, refused with 12 STALE when a stop came since) and the reply cache.
REVISION = 2
CONDITIONAL_CLEAR_REVISION = 2
MAX_COUNT = 4_294_967_295  # STAT estops is a 32-bit unsigned counter
REPLY_CACHE = 4  # checked state-changing frames whose replies a firmware keeps (at least)
MAX_FRAME = 512  # bytes from "$" to the end-of-line, inclusive; 48 channels of "-300000" fit
MAX_CHANNELS = 48
MAX_ID = 65535
UNSOLICITED_ID = 0  # frames the firmware sends on its own (telemetry, events) carry id 0

TELEMETRY_MIN_MS = 20
TELEMETRY_MAX_MS = 60_000
NO_VALUE = "-"  # a reading a channel has no sensor for


class Err(enum.IntEnum):
    """Error codes of ``ER <code> <NAME> [detail]`` replies."""

    BADFRAME = 1  # checksum, framing or length (unsolicited, id 0: the id cannot be trusted)
    SYNTAX = 2  # arguments malformed or of the wrong count
    UNKNOWN = 3  # unknown verb
    RANGE = 4  # a value outside the channel's limits
    CHANNEL = 5  # no such channel
    ESTOP = 6  # motion refused: emergency stop latched
    WDOG = 7  # motion refused: the watchdog tripped
    FAULT = 8  # motion refused: a channel fault (stall) latched
    RESET = 9  # motion refused: the firmware (re)booted and the host has not acknowledged it
    INTERNAL = 10  # the firmware failed handling a valid request; it keeps serving
    BUSY = 11  # a shared line's second connection asked for what only the motion owner may do
    STALE = 12  # a conditional CLEAR refused: the ESTOP count moved since the host read it (revision 2)


# Latched conditions refuse motion until CLEAR; each has the error code it refuses with.
LATCHES = {"ESTOP": Err.ESTOP, "WDOG": Err.WDOG, "FAULT": Err.FAULT, "RESET": Err.RESET}

# Verbs a host may send again after a timeout: repeating them leaves the robot as one copy
# would (SET/SETALL are absolute, reads have no effect; a revision-2 firmware answers a
# repeated ESTOP from its reply cache, so it is counted once). A bare CLEAR is the exception:
# a retry could clear an emergency stop raised between the two copies; the conditional form
# (with arguments) is safe to repeat, see `retryable`.
IDEMPOTENT = frozenset({"HELLO", "CHAN", "SET", "SETALL", "HOLD", "POS", "LEN", "CUR", "IMU", "STAT",
                        "PING", "ESTOP", "TELEM", "BYE"})
REQUESTS = IDEMPOTENT | {"CLEAR"}
MOTION = frozenset({"SET", "SETALL"})  # refused while a latch is set
# Verbs whose replies a revision-2 firmware caches by (id, body CRC): a repeated copy is
# answered again and not carried out again (reads are simply answered again).
CHANGES_STATE = frozenset({"SET", "SETALL", "HOLD", "ESTOP", "CLEAR", "TELEM", "BYE"})


def retryable(verb: str, args=()) -> bool:
    """May a host send this command again with the same id? Every verb but a bare CLEAR: the
    conditional `CLEAR <latches> <estops>` names the stop count it saw, so a stop that came
    between two copies makes the second one STALE instead of clearing it."""
    return verb in IDEMPOTENT or (verb == "CLEAR" and bool(args))

# What a connection other than the motion owner may send on a line shared by several hosts
# (`tenslab sim serve` over TCP): reads, the emergency stop, and leaving. Anything else is
# refused with BUSY; its frames never feed the owner's watchdog.
OBSERVER = frozenset({"HELLO", "CHAN", "POS", "LEN", "CUR", "IMU", "STAT", "PING", "ESTOP", "BYE"})

# IMU replies are integers (docs/protocol.md "IMU"): a unit quaternion's components in
# millionths, the accelerometer's specific force in mm/s^2. A firmware with an IMU says
# imu=1 in HELLO; a host never asks one that does not.
QUATERNION_SCALE = 1_000_000
ACCELERATION_UNIT = 1e-3  # m/s^2 per wire unit

BAD_FRAME_REPLIES_PER_S = 50  # BADFRAME reports are rate limited: junk in never floods the host


def split_fields(args) -> tuple[list[str], dict[str, str]]:
    """(positional values, {key: value}) of a frame's arguments (``key=value`` are fields)."""
    values, fields = [], {}
    for arg in args:
        key, sep, value = arg.partition("=")
        if sep:
            fields[key] = value
        else:
            values.append(arg)
    return values, fields


def mask_to_hex(flags) -> str:
    """Channel flags -> hex mask, channel i is bit i (e.g. [1, 0, 1] -> "5")."""
    value = 0
    for i, flag in enumerate(flags):
        if flag:
            value |= 1 << i
    return f"{value:x}"


def hex_to_mask(text: str, n: int) -> list[bool]:
    """Hex mask -> n channel flags; InvalidValue (a ValueError) if it is not hex or names a channel >= n."""
    value = int(text, 16)
    if value < 0 or value >> n:
        raise InvalidValue(f"channel mask {text!r} names channels beyond {n}")
    return [bool(value >> i & 1) for i in range(n)]
