"""The duck types of the runner, as `typing.Protocol`s: what the executor needs of a journal,
a robot and a sink. Nothing here runs; type checkers and readers use them.

    Journal  MemoryJournal (dry runs, runner/executor.py) or RunFolder (runner/store.py)
    Robot    DriverRobot (runner/robot.py), or a test's robot over the simulated firmware
    Sink     Progress (runner/progress.py), Dashboard (runner/dashboard.py)

The calibration's measurers (DriverMeasurer, SolverMeasurer) follow
`tenslab.calibration.record.Measurer`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    import numpy as np

    from .records import Kind
    from .robot import Reading


@runtime_checkable
class Journal(Protocol):
    def append(self, kind: Kind, **fields) -> dict:
        """Keep one record (runner/records.py) and return it as kept."""

    def records(self) -> list[dict]:
        """Every record kept, in order."""

    def write_manifest(self, **changes) -> None:
        """Note where the run is (a no-op in memory)."""


@runtime_checkable
class Robot(Protocol):
    def command(self, d: np.ndarray, ramp_speed: float) -> None:
        """Start ramping to actuation d (m) at ramp_speed (m/s)."""

    def read(self) -> Reading:
        """One sensor reading (a DriverError if the link or firmware fails)."""

    def safe_state(self) -> str:
        """Stop every actuator; says what was done."""

    def stats(self) -> dict:
        """The link's counters (tenslab.drivers.LinkStats as a dict)."""


@runtime_checkable
class Sink(Protocol):
    def handle(self, record: dict) -> None:
        """Show one journal record as it is written."""
