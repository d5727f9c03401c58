"""Errors raised when a robot definition cannot be used."""

from ..errors import TenslabError


class RobotFileError(TenslabError):
    """A robot file is missing, malformed or inconsistent; the message names file and key."""
