"""What the executor needs of a robot, on top of the drivers' `RobotDriver` (tenslab.drivers).

The executor only ever commands an actuation, reads the sensors, and puts the robot in its
safe state; this module adapts the robot-level driver to exactly that, in SI units and the
robot model's edge order.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from .records import Kind

if TYPE_CHECKING:
    from ..drivers.robot import Imu


@dataclasses.dataclass
class Reading:
    """One reading of the robot's sensors; NaN where an edge has no sensor."""

    lengths: np.ndarray  # [E] node-to-node edge lengths, m
    actuator: np.ndarray | None = None  # [E] actuator / string lengths, m
    tension: np.ndarray | None = None  # [E] N, if the firmware estimates it
    moving: bool | None = None  # the firmware's own "still moving" flag, if it has one
    ground: tuple[int, ...] | None = None  # nodes touching the floor (robot file order), if it has contact sensors
    imu: Imu | None = None  # orientation and specific force, if the firmware has an IMU (HELLO imu=1)
    stances: tuple[tuple[int, ...], ...] = ()  # stances the firmware counted since the last reading, oldest first


def sim_start_url(experiment) -> str:
    """The experiment's port; a simulated robot on the MuJoCo plant (sim://...physics=mujoco)
    without a `base=` is set down on the base of the run's first policy, as a person would set
    the robot down to start the experiment (the plant's default is the robot's first polygon)."""
    import urllib.parse
    url = experiment.port
    parts = urllib.parse.urlsplit(url)
    query = dict(urllib.parse.parse_qsl(parts.query, keep_blank_values=True))
    if parts.scheme.lower() != "sim" or query.get("physics") != "mujoco" or "base" in query or not experiment.units:
        return url
    first = experiment.units[0].parts[0]
    if first.base is None:
        return url
    labels = ",".join(str(first.robot.label(n)) for n in first.base)
    return urllib.parse.urlunsplit(parts._replace(query=parts.query + ("&" if parts.query else "") + f"base={labels}"))


class DriverRobot:
    """A robot reached through tenslab.drivers (any pyserial URL: sim://, socket://, /dev/tty...)."""

    def __init__(self, driver, what: str = "run"):
        self.driver = driver
        self.what = what  # "run", "calibration session": in what it says of its own stops
        self._record = None  # the run's journal (Executor.record), once prepare() gave it
        self._stances_seen = None  # the firmware's stance count at the last reading (STAT gndh=)
        self._requests_seen = 0  # the port owner's stop requests journalled so far

    @classmethod
    def open(cls, url: str, robot) -> "DriverRobot":
        from ..drivers import connect
        return cls(connect(url, robot))

    @property
    def info(self) -> dict:
        """The firmware's handshake (protocol version, robot type, serial, channels, limits)."""
        info = self.driver.handshake.as_dict()
        channels = info.pop("channels")
        return info | {"n_channels": len(channels)}

    @property
    def actuator_speed_m_s(self) -> float:
        """The slowest actuator's speed (the firmware's, per second of its clock): what every ramp is capped at."""
        return min(e.speed_m_s for e in self.driver.edges)

    def prepare(self, resumed: bool, records=(), record=None) -> None:
        """Before the first command: what is latched, and whether this run may clear it.

        A new run clears nothing: a latch someone else set refuses the first command, and the
        run stops saying so. A resumed run clears the emergency stop only if it is provably
        the one its own interrupted attempt latched (the firmware's ESTOP count, STAT
        ``estops``, is still the one that attempt journalled): a stop a person asked for is
        cleared only by a person. It clears WDOG, FAULT and RESET (the host's own loss, a
        stall, a boot) and journals every latch it finds and what it did. The clear is the
        conditional one, at the count read here: a stop arriving in between stays latched.
        """
        self._record = record
        status = self.driver.status()
        if not (resumed and status.latches):
            return
        found = list(status.latches)
        if "ESTOP" in status.latches:
            own = _own_estop(records, self.driver.handshake.serial, status.estops)
            if not own:
                why = _estop_owner_text(records, self.driver.handshake.serial, status.estops)
                self._journal(Kind.ROBOT_LATCH, latches=found, estops=status.estops, action="refused", why=why)
                from .stops import RunStopped
                from .store import INTERRUPTED
                raise RunStopped(INTERRUPTED, f"the robot's emergency stop is latched and this {self.what} did not latch it "
                                              f"({why}); a resume never clears a person's stop. Clear it on purpose "
                                              f"with: tenslab estop --port {self._url} --clear, then resume again")
        self._clear(found, status.estops,
                    f"this {self.what}'s own emergency stop" if "ESTOP" in found else "left by the interrupted attempt")

    def _clear(self, found: list, estops, why: str) -> None:
        """The conditional CLEAR of what prepare found; a stop that came since (STALE), or a
        firmware without the conditional form, refuses the resume and leaves every latch."""
        from ..drivers.errors import NoConditionalClear, StaleClear
        try:
            self.driver.clear_latches(found, estops)
        except (StaleClear, NoConditionalClear) as exc:
            self._journal(Kind.ROBOT_LATCH, latches=found, estops=estops, action="refused", why=str(exc))
            from .stops import RunStopped
            from .store import INTERRUPTED
            raise RunStopped(INTERRUPTED, f"resume refused, nothing moved: {exc}") from None
        self._journal(Kind.ROBOT_LATCH, latches=found, estops=estops, action="cleared", why=why)

    @property
    def _url(self) -> str:
        return getattr(self.driver.link, "url", None) or "URL"

    def _journal(self, kind: str, **fields) -> None:
        if self._record is not None:
            self._record(kind, **fields)

    def check(self, d: np.ndarray) -> None:
        """LengthOutOfRange if the driver would refuse d (its calibrated ranges); sends nothing."""
        self.driver.units(np.asarray(d, dtype=float))

    def command(self, d: np.ndarray, ramp_speed: float) -> None:
        """Ramp to d (the driver checks every limit first); the executor's settle loop waits."""
        self.driver.command(np.asarray(d, dtype=float), ramp_speed=ramp_speed, wait=False)

    def read(self) -> Reading:
        from ..drivers import DriverError
        self._journal_stop_requests()
        m = self.driver.measure()
        if m.status.latches or m.status.faults.any():  # an e-stop, a watchdog trip or a stall
            raise DriverError(self.driver.latch_message(m.status))
        return Reading(lengths=m.edge_lengths, actuator=m.d, tension=m.tensions,
                       moving=bool(m.status.moving.any()), ground=m.status.ground, imu=m.imu,
                       stances=self._new_stances(m.status.stances))

    def poll(self) -> Reading:
        """A settle poll: edge lengths and the status only (LEN, STAT; no positions, currents
        or IMU), so a poll fits the experiment's poll_s at 115200 baud; the measure phase
        reads everything (read())."""
        from ..drivers import DriverError
        lengths, status = self.driver.settle_reading()
        if status.latches or status.faults.any():
            raise DriverError(self.driver.latch_message(status))
        return Reading(lengths=lengths, moving=bool(status.moving.any()), ground=status.ground,
                       stances=self._new_stances(status.stances))

    def _new_stances(self, history) -> tuple[tuple[int, ...], ...]:
        """The stances counted since the last reading (STAT gndh=): none at the first reading, or
        after a firmware reset (its count starts again); the most the firmware still lists."""
        if history is None:
            return ()
        count, stances = history
        seen, self._stances_seen = self._stances_seen, count
        if seen is None or count < seen:
            return ()
        return stances[len(stances) - min(count - seen, len(stances)):]

    def safe_state(self) -> str:
        """Emergency stop: the firmware halts every actuator and refuses motion until cleared.

        The stop is journalled as this run's own (with the firmware's ESTOP count) only when
        nobody else's stop was latched before it and none came between: then a resume may
        clear it; any other stop only a person clears."""
        before = self._status_or_none()
        self.driver.estop()
        after = self._status_or_none()
        self._journal_stop_requests()
        if before is not None and "ESTOP" in before.latches:
            return "emergency stop latched (it already was, not by this run: a resume will not clear it)"
        own = (before is not None and after is not None and before.estops is not None and after.estops is not None
               and after.estops == before.estops + 1)
        if own:
            self._journal(Kind.ROBOT_LATCH, event="own_estop", serial=self.driver.handshake.serial, estops=after.estops)
            return "emergency stop latched (actuators halted; --resume clears it)"
        return "emergency stop latched (actuators halted; clear it with tenslab estop --clear before --resume)"

    def _journal_stop_requests(self) -> None:
        """Journal the stops other processes asked for through the port's owner (the control
        thread took them; the journal is written on this thread only), saying which came late
        (this process was frozen or busy: the asker may have gone to the robot itself)."""
        from ..portowner import held_here
        port_owner = held_here(self._url)
        requests = [] if port_owner is None else port_owner.requests
        seen = self._requests_seen
        for request in requests[seen:]:
            late = (f"received {request['late_s']:.2f} s after it was sent: late" if request.get("late")
                    else "received at once")
            self._journal(Kind.ROBOT_LATCH, event="estop_request", estops=None, **request,
                          text=f"emergency stop asked for by process {request.get('from_pid')}, {late}")
        self._requests_seen = len(requests)

    def _status_or_none(self):
        from ..drivers import DriverError
        try:
            return self.driver.status()
        except DriverError:
            return None

    def stats(self) -> dict:
        return dataclasses.asdict(self.driver.link.stats)

    def close(self) -> None:
        self.driver.close()


def _own_estop(records, serial: str, estops) -> bool:
    """The latched ESTOP is the last one this run journalled as its own, and none came since."""
    own = [r for r in records if r.get("kind") == Kind.ROBOT_LATCH and r.get("event") == "own_estop"]
    return bool(own) and estops is not None and own[-1]["serial"] == serial and own[-1]["estops"] == estops


def _estop_owner_text(records, serial: str, estops) -> str:
    own = [r for r in records if r.get("kind") == Kind.ROBOT_LATCH and r.get("event") == "own_estop"]
    if estops is None:
        return "the firmware does not count its stops, so it cannot be told from a person's"
    if not own or own[-1]["serial"] != serial:
        return f"latched by a person or another program: this run never stopped robot {serial}"
    later = estops - own[-1]["estops"]
    return (f"latched by a person or another program: {later} emergency stop(s) since this run's own "
            f"(firmware ESTOP count {own[-1]['estops']} -> {estops})")
