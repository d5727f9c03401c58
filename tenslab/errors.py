"""One hierarchy for everything tenslab raises on purpose, rooted in `TenslabError`.

    TenslabError                    a problem with the user's input or set-up (the CLI prints it
    |                               as one line and exits 1; anything else is a bug)
    +-- InvalidValue (ValueError)   an argument a function cannot use: an unknown node label,
    |                               numbering or edge name, an option out of range
    +-- RobotFileError, PolicyFileError, ExperimentFileError, CalibrationFileError, ...
    +-- DriverError (OSError)       tenslab.drivers: the robot or its link (pyserial's
    |                               SerialException is an OSError too)
    +-- RunStopped                  tenslab.runner: a run that cannot go on

Catch `TenslabError` to handle every expected failure; a caller used to Python's own
conventions can still catch `ValueError` for a bad argument and `OSError` for the hardware.
"""


class TenslabError(Exception):
    """A problem with the user's input or set-up; the message says what and where."""


class InvalidValue(TenslabError, ValueError):
    """An argument a function cannot use; also a ValueError, as Python expects of a bad argument."""
