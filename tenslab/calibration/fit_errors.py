"""The in-robot fit's own error: a recording that cannot support the fit (calibration.fit)."""

from ..errors import TenslabError


class InRobotFitError(TenslabError):
    """The recording cannot support an in-robot fit; the message says what is missing."""
