"""How a run stops: the exceptions the executor, the robot adapter, the session and the
calibration session share (below all of them, so each imports them downward)."""

from __future__ import annotations

from ..errors import TenslabError


class RunStopped(TenslabError):
    """The run cannot go on; `status` is how the run ends ("failed" or "interrupted")."""

    def __init__(self, status: str, reason: str):
        super().__init__(reason)
        self.status, self.reason = status, reason


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C."""
