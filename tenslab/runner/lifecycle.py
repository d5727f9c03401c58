"""One session engine: how an attempt on a robot lives and ends, for a run (runner/session.py)
and a calibration on the robot (cli/calibrate_cmd.py) alike.

    life = Lifecycle(folder, Kind.RUN_END, port=url, resumed=False, done=[])
    status, reason = life.live(body, finish)

`live` takes Ctrl-C and SIGTERM while the robot may move (`on_stop_signals`), opens the
journal and starts the folder's attempt, runs `body(life)` and sorts how it ended: completed,
interrupted (Ctrl-C, SIGTERM), stopped (RunStopped) or failed (a TenslabError, a full disk, a
port gone; anything else is a bug, journalled and raised). A robot the body armed (`life.arm`: connected and cleared to move) and that did
not complete is put in its safe state by `life.stop` (the one stop path: `SafeStop`), the
journal gets `stopped` and the end record, and `finish(life, status, reason)` does the
finishing writes with Ctrl-C and SIGTERM deferred until they are done (`signals_wait`);
then the folder's lock is let go and the signal handlers are put back.

The stop is the robot's `safe_state` (runner/robot.py's DriverRobot): the emergency stop,
journalled as this session's own (with the firmware's ESTOP count) when nobody else's came
between, so that its resume may clear it and only it; a person's stop only a person clears.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from typing import Callable

from ..errors import TenslabError
from .records import Kind
from .stops import RunStopped, Terminated
from .store import COMPLETED, FAILED, INTERRUPTED, RunWriteError


def stop_robot(robot) -> str:
    """The robot's safe state, in words; never raises (the link may be the very thing that failed)."""
    if robot is None:
        return "no robot connected"
    try:
        return robot.safe_state()
    except Exception as exc:  # noqa: BLE001
        return f"NOT stopped: could not reach the robot to stop it ({exc}); stop it by hand"


class SafeStop:
    """The one stop of an attempt: the robot put in its safe state and `stopped` journalled, once."""

    def __init__(self, record: Callable):
        self.record = record  # the journal's writer (a run's: Executor.record, which feeds its sinks too)
        self.state: str | None = None  # the robot's safe state, once stopped
        self.reason: str | None = None

    def __call__(self, robot, reason: str, **where) -> None:
        if self.state is not None:
            return
        self.state, self.reason = stop_robot(robot), reason
        try:
            self.record(Kind.STOPPED, reason=reason, safe_state=self.state, **where)
        except RunWriteError:
            pass  # the robot is stopped; a full disk cannot take the record of it (the reason says so)


class Lifecycle:
    """One attempt of a session folder (a run's, a calibration's) on a robot: see the module docstring."""

    def __init__(self, folder, end: Kind, *, port, resumed: bool, done, what: str = "run",
                 interrupted: Callable[[str], str] | None = None, port_errors: bool = False):
        self.folder, self.end, self.what = folder, end, what
        # an OSError out of the body is the port's (a body reading the port itself: the
        # calibration's measurer), else a bug (a run's executor turns link errors into its own)
        self.port_errors = port_errors
        self.port, self.resumed, self.done = port, resumed, done
        self.interrupted = interrupted or (lambda signal_name: signal_name)  # the reason of a Ctrl-C/SIGTERM
        self.stop = SafeStop(folder.append)
        self.robot = None  # armed: connected and cleared to move (stopped if the attempt does not complete)
        self.attempt: int | None = None

    def arm(self, robot) -> None:
        """From here on, an attempt that does not complete puts `robot` in its safe state."""
        self.robot = robot

    def disarm(self) -> None:
        """A robot refused before anything moved (another robot, a latch): left as it is."""
        self.robot = None

    def safe_stop(self, reason: str, **where) -> None:
        self.stop(self.robot, reason, **where)

    def live(self, body: Callable, finish: Callable) -> tuple[str, str | None]:
        """body(self), then finish(self, status, reason) -> (status, reason); returns the latter."""
        status, reason = FAILED, f"the {self.what} did not start"
        restore = on_stop_signals()
        finishing = contextlib.ExitStack()
        try:
            self.folder.open_journal()
            self.attempt = self.folder.start_attempt(port=self.port, resumed=self.resumed, done=self.done)
            if self.folder.manifest.get("started") is None:
                self.folder.write_manifest(started=self.folder.manifest["attempts"][0]["started"])
            try:
                body(self)
                status, reason = COMPLETED, None
            except KeyboardInterrupt as exc:
                status = INTERRUPTED
                # the body's own stop said where it was stopped (a run's step and stage)
                reason = self.stop.reason or self.interrupted("SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C")
            except RunStopped as exc:
                status, reason = exc.status, exc.reason
            except RunWriteError as exc:  # disk full: the robot is stopped, the session stays resumable
                status, reason = FAILED, str(exc)
            except TenslabError as exc:
                status, reason = FAILED, str(exc)
            except Exception as exc:
                if isinstance(exc, OSError) and self.port_errors:  # a cable pulled: said, not a traceback
                    status, reason = FAILED, f"the port {self.port} failed: {exc}"
                else:
                    status, reason = FAILED, f"internal error: {type(exc).__name__}: {exc}"
                    raise
            finally:
                if status != COMPLETED and self.robot is not None:
                    self.safe_stop(reason)
                finishing.enter_context(signals_wait(self.what))
                self.folder.free_reserve()  # the space kept for the end record: a disk-full stop still journals why
                try:
                    self.stop.record(self.end, status=status, reason=reason)
                except RunWriteError:
                    pass  # the reason already says the folder cannot be written; the manifest may still be
        except RunWriteError as exc:  # before the body ran: the journal or manifest cannot be written
            status, reason = FAILED, str(exc)
        finally:
            try:
                with finishing:
                    status, reason = finish(self, status, reason)
                    self.folder.release()
            finally:
                restore()  # after `finishing` put back the handlers it deferred (ours): else SIGTERM stays ours
        return status, reason


@contextlib.contextmanager
def signals_wait(what: str = "run"):
    """Ctrl-C and SIGTERM wait until the finishing writes are done (they take milliseconds):
    a session is never left half-written by an impatient second Ctrl-C."""
    caught = []
    previous = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[signum] = signal.signal(signum, lambda n, frame: caught.append(n))
        except ValueError:  # not the main thread: nothing to defer
            pass
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if caught:
            print(f"tenslab: {signal.Signals(caught[0]).name} came while the {what}'s files were written; "
                  f"they were finished first", file=sys.stderr, flush=True)


def on_stop_signals():
    """While a robot may move, Ctrl-C (SIGINT) raises KeyboardInterrupt and SIGTERM raises
    Terminated (a KeyboardInterrupt) in the main thread; returns the undo.

    SIGINT is set even where this process inherited it ignored (a job started in the
    background by a shell without job control, a nohup'd script, a pytest-xdist worker's
    child): Python then installs no handler of its own, and `kill -INT` would go unheard
    while the robot moves. A person's stop is never ignored."""
    if os.name != "posix":
        return lambda: None
    try:
        previous = {signal.SIGTERM: signal.signal(signal.SIGTERM, _raise_terminated),
                    signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler)}
    except ValueError:  # not the main thread
        return lambda: None

    def undo():
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return undo


def _raise_terminated(signum, frame):
    raise Terminated()
