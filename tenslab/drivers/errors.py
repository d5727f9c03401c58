"""What the host side of the serial link raises.

Every error is a TenslabError, so the command line prints it as one line, and an OSError,
as pyserial's SerialException is, so code written for pyserial catches it too; a runner
catches `DriverError` to report a failed step with its reason. A command either returns
(done) or raises exactly one of these (a reported failure).
"""

from __future__ import annotations

from ..errors import TenslabError


class DriverError(TenslabError, OSError):
    """Anything that stopped a command to the robot."""


class RobotMismatch(DriverError):
    """The firmware drives a different robot (channel count, kinds or edges) than the model given."""


class LengthOutOfRange(DriverError):
    """A length outside an edge's calibrated range; raised before anything is sent."""


class LinkError(DriverError):
    """The serial link failed: no valid reply, the port is gone, or the far end is not ours."""


class LinkTimeout(LinkError):
    """No valid reply in time (after the retries an idempotent command is allowed)."""


class LinkDown(LinkError):
    """The port failed and could not be reopened within the reconnect time."""


class FirmwareError(DriverError):
    """The firmware answered with an error code (docs/protocol.md, "Error codes")."""

    def __init__(self, verb: str, code: int, name: str, detail: str = ""):
        text = f"firmware refused {verb}: error {code} {name}"
        super().__init__(f"{text} ({detail})" if detail else text)
        self.verb, self.code, self.name, self.detail = verb, code, name, detail


class StaleClear(DriverError):
    """A conditional CLEAR refused (12 STALE): an emergency stop arrived after the host read the
    status it acted on; nothing was cleared and the stop stays latched."""


class NoConditionalClear(DriverError):
    """The firmware lacks the conditional CLEAR (protocol revision 2), so the host clears nothing
    on its own: a person clears with `tenslab estop --port URL --clear`."""


class GuardTripped(DriverError):
    """A host-side guard (stall, over-tension, settle time) stopped a motion; the robot was told to hold."""
