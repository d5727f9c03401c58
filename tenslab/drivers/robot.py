"""The robot-level driver: a whole actuation vector in, every measurement out.

    >>> driver = RobotDriver(Link.open("sim://six-rod?seed=1"))
    >>> driver.command(d, ramp_speed=0.02)     # m, m/s: validated, ramped, waits until settled
    >>> m = driver.measure()                   # m.d, m.edge_lengths, m.currents_mA, m.tensions, m.status

`command` checks every length against its edge's range before it sends anything, then moves
all edges together along a straight line from where they are to the target (each edge's
share of the way is the same at every instant) at no more than `ramp_speed` for the edge
that moves most, sending a SETALL every `ramp_interval` s, and waits until the firmware
reports that nothing moves. It raises (a DriverError) when a guard trips, a latch (ESTOP,
WDOG, FAULT, RESET) refuses motion, or the link fails; a runner reports that with the step.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from . import protocol
from .edges import ChannelInfo, SpoolMotorEdge, edge_for
from .errors import DriverError, FirmwareError, GuardTripped, LinkError, NoConditionalClear, RobotMismatch, StaleClear
from .link import Link

KIND_OF_ROBOT = {"linear-actuator": "lin", "spool": "spool"}


@dataclasses.dataclass(frozen=True)
class Handshake:
    """What the firmware says it is (HELLO and CHAN); a calibration file records it."""

    protocol: int
    robot: str
    firmware: str
    serial: str
    boot: int
    watchdog_s: float
    watchdog_action: str
    max_frame: int
    channels: tuple[ChannelInfo, ...]
    imu: bool = False  # HELLO says imu=1 (a firmware of before the IMU says nothing: none)

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    def as_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["channels"] = [dataclasses.asdict(ch) for ch in self.channels]
        return out


@dataclasses.dataclass(frozen=True)
class Status:
    firmware_ms: int
    state: str  # READY | MOVING | ESTOP | WDOG | FAULT | RESET
    latches: tuple[str, ...]
    moving: np.ndarray  # [channels] bool
    faults: np.ndarray  # [channels] bool: stall latched
    boot: int
    bad_frames: int  # frames the firmware rejected since boot
    estops: int | None = None  # ESTOP requests the firmware ever accepted (None: it does not say)
    ground: tuple[int, ...] | None = None  # nodes touching the floor, robot file order (None: no contact sensors)
    # (n, stances): the last stances the firmware counted, oldest first, as node tuples, the newest
    # being number n since boot (STAT gndh=; None: the firmware keeps no stance history)
    stances: tuple[int, tuple[tuple[int, ...], ...]] | None = None

    @classmethod
    def from_fields(cls, fields: dict, n: int) -> "Status":
        try:
            latch = fields["latch"]
            estops = int(fields["estops"]) if "estops" in fields else None
            ground = _bits(int(fields["gnd"], 16)) if "gnd" in fields else None
            stances = _stances(fields["gndh"]) if "gndh" in fields else None
            return cls(int(fields["t"]), fields["st"], () if latch == protocol.NO_VALUE else tuple(latch.split(",")),
                       np.array(protocol.hex_to_mask(fields["mv"], n)), np.array(protocol.hex_to_mask(fields["flt"], n)),
                       int(fields["boot"]), int(fields["bad"]), estops, ground, stances)
        except (KeyError, ValueError) as exc:
            raise DriverError(f"malformed STAT reply {fields}: {exc}") from None


def _stances(text: str) -> tuple[int, tuple[tuple[int, ...], ...]]:
    """STAT ``gndh=n:m1,m2,...`` (``n:-``: none yet) -> (n, node tuples oldest first)."""
    count, sep, masks = text.partition(":")
    if not sep or int(count) < 0:
        raise ValueError(f"gndh={text!r} is not n:mask,mask,...")
    stances = () if masks == protocol.NO_VALUE else tuple(_bits(int(m, 16)) for m in masks.split(","))
    return int(count), stances


def _bits(value: int) -> tuple[int, ...]:
    if value < 0:
        raise ValueError(f"negative mask {value}")
    return tuple(i for i in range(value.bit_length()) if value >> i & 1)


@dataclasses.dataclass(frozen=True)
class Measurement:
    """One reading of everything, SI units (NaN where a channel has no such sensor)."""

    time: float  # host clock (time.time()) when the reading began
    firmware_ms: dict  # {"POS": ms, "LEN": ms, "CUR": ms} firmware time of each reading
    units: np.ndarray  # [E] actuator positions, firmware units
    d: np.ndarray  # [E] actuation through each edge's calibration, m
    edge_lengths: np.ndarray  # [E] node-to-node lengths from the edge-length sensors, m
    currents_mA: np.ndarray  # [E]
    tensions: np.ndarray  # [E] from motor current (spool edges), N
    status: Status
    imu: "Imu | None" = None  # None: the firmware has no IMU (HELLO without imu=1)


@dataclasses.dataclass(frozen=True)
class Imu:
    """One IMU reading (docs/protocol.md "IMU"), SI units."""

    firmware_ms: int
    quaternion: np.ndarray  # [4] w, x, y, z: body frame -> world (z up), unit
    specific_force: np.ndarray  # [3] accelerometer, body frame, m/s^2 (at rest: 9.81 m/s^2 upwards)

    @property
    def gravity_direction(self) -> np.ndarray:
        """[3] unit vector of gravity (down) in the body frame, from the accelerometer at rest."""
        return -self.specific_force / np.linalg.norm(self.specific_force)


def read_handshake(link: Link) -> Handshake:
    """HELLO and every CHAN: what the firmware is (reads only; changes nothing)."""
    retries = getattr(link, "handshake_retries", None)  # reads only: as many tries as the link's handshake
    hello = link.request("HELLO", retries=retries).fields
    try:
        n = int(hello["ch"])
    except (KeyError, ValueError):
        raise DriverError(f"malformed HELLO reply {hello}: no channel count") from None
    channels = tuple(ChannelInfo.from_fields(link.request("CHAN", i, retries=retries).fields) for i in range(n))
    try:
        return Handshake(int(hello["proto"]), hello["robot"], hello["fw"], hello["sn"], int(hello["boot"]),
                         int(hello["wd"]) / 1000.0, hello["wdmode"], int(hello["maxlen"]), channels,
                         hello.get("imu") == "1")
    except (KeyError, ValueError) as exc:  # (only the parsing: no request in here)
        raise DriverError(f"malformed HELLO reply {hello}: {exc}") from None


def read_status(link: Link, n_channels: int) -> Status:
    return Status.from_fields(link.request("STAT").fields, n_channels)


class RobotDriver:
    """Drive a robot over a `Link`: handshake, validated ramped commands, measurements."""

    def __init__(self, link: Link, robot=None, calibrations=None, *, ramp_interval: float = 0.05,
                 max_tension_N: float | None = None, clear_reset: bool = True, clock=time.monotonic,
                 sleep=time.sleep):
        """robot: a Robot, a shipped name or file, or None (the robot the firmware names).
        calibrations: {edge index: calibration} or a sequence (None: nominal).
        clear_reset: acknowledge a fresh boot (RESET as the only latch) on connecting; an
        emergency stop is never cleared here.
        clock, sleep: the wall clock that paces ramps and bounds waits (injected by tests, as
        the sim hub's clock is; the link keeps real time for its replies)."""
        from ..robots import load_robot
        self.link, self.clock, self.sleep = link, clock, sleep
        self.handshake = read_handshake(link)
        robot = self.handshake.robot if robot is None else robot
        self.robot = load_robot(robot) if isinstance(robot, str) else robot
        self._check_robot()
        calibrations = dict(enumerate(calibrations)) if isinstance(calibrations, (list, tuple)) else (calibrations or {})
        extra = {} if max_tension_N is None else {"max_tension_N": max_tension_N}
        self.edges = [edge_for(ch, calibrations.get(e), limits=(self.robot.d_min[e], self.robot.d_max[e]), link=link,
                               name=self.robot.edge_name(e), **(extra if ch.kind == "spool" else {}))
                      for e, ch in enumerate(self.handshake.channels)]
        self.ramp_interval = ramp_interval
        self.notice = ""  # why a latch was left for a person (a firmware without the conditional CLEAR)
        if clear_reset:
            self._acknowledge_boot()

    def _acknowledge_boot(self) -> None:
        """Acknowledge a fresh boot (RESET the only latch) with the conditional CLEAR of RESET at
        the ESTOP count STAT showed: a stop that arrives in between makes it STALE (StaleClear:
        the stop stays latched), never cleared. A firmware without the conditional form keeps
        its RESET latch (`notice` says why; its first motion is refused with 9 RESET)."""
        retries = self.link.handshake_retries  # STAT and the conditional CLEAR are safe to repeat
        status = Status.from_fields(self.link.request("STAT", retries=retries).fields, len(self.edges))
        if status.latches != ("RESET",):
            return
        if not self.conditional_clear:
            self.notice = self.no_conditional_clear_text()
            return
        self.clear_latches(("RESET",), status.estops, retries=retries)

    def _check_robot(self) -> None:
        robot, hs = self.robot, self.handshake
        if hs.n_channels != robot.n_edges:
            raise RobotMismatch(f"firmware {hs.serial} reports {hs.n_channels} channels; robot {robot.name!r} has "
                               f"{robot.n_edges} edges")
        kind = KIND_OF_ROBOT[robot.edge_kind]
        for e, ch in enumerate(hs.channels):
            if ch.kind != kind:
                raise RobotMismatch(f"firmware channel {e} is {ch.kind!r}; robot {robot.name!r} has {kind!r} edges")
            if ch.edge and ch.edge != robot.edge_name(e):
                raise RobotMismatch(f"firmware channel {e} drives edge {ch.edge}; robot {robot.name!r} has edge "
                                   f"{robot.edge_name(e)} there (another numbering or robot file?)")

    # -- commands ----------------------------------------------------------------------
    def units(self, d) -> list[int]:
        """Firmware units of a whole actuation vector; LengthOutOfRange names the first bad edge."""
        d = np.asarray(d, dtype=float)
        if d.shape != (len(self.edges),):
            raise DriverError(f"an actuation for {self.robot.name!r} has {len(self.edges)} lengths, not {d.shape}")
        return [edge.to_units(v) for edge, v in zip(self.edges, d)]

    def set_all(self, d) -> None:
        """One SETALL of a whole vector (validated first); the actuators go at their own speed."""
        try:
            self.link.request("SETALL", *self.units(d))
        except FirmwareError as exc:
            if exc.code == protocol.Err.RESET and self.notice:  # say why the boot was not acknowledged
                raise FirmwareError(exc.verb, exc.code, exc.name, f"{exc.detail}; {self.notice}") from None
            raise

    def command(self, d, ramp_speed: float = 0.01, *, wait: bool = True, timeout: float | None = None) -> None:
        """Move to actuation d (m) along a ramp of at most `ramp_speed` (m/s); see the module docstring."""
        if not ramp_speed > 0:
            raise DriverError(f"ramp_speed must be > 0 m/s, not {ramp_speed}")
        target = np.asarray(d, dtype=float)
        self.units(target)  # every length is checked before anything is sent
        start = self.present_actuation()
        speed = min(ramp_speed, min(e.speed_m_s for e in self.edges))
        distance = float(np.max(np.abs(target - start)))
        # speeds are the robot's own (per second of its clock); a simulated robot's clock may
        # run faster than the wall clock, so each wall-clock interval covers that much more
        steps = max(1, math.ceil(distance / (speed * self.ramp_interval * self.link.timescale)))
        for k in range(1, steps + 1):
            sent = self.clock()
            self.set_all(start + (target - start) * (k / steps))
            self._guard()
            # pace from this step, never catch up: after a late step the next one still waits a
            # whole interval, so no edge ever goes faster than ramp_speed on average
            pause = sent + self.ramp_interval - self.clock()
            if k < steps and pause > 0:
                self.sleep(pause)
        if wait:
            slowest = min(e.speed_m_s for e in self.edges)
            self.wait_settled(timeout if timeout is not None else
                              (1.0 + 2.0 * distance / slowest) / self.link.timescale)

    def wait_settled(self, timeout: float, poll: float = 0.02) -> Status:
        """Poll until nothing moves; GuardTripped on a stall, a latch or when `timeout` s pass."""
        deadline = self.clock() + timeout
        while True:
            status = self.status()
            if status.faults.any() or status.latches:
                raise GuardTripped(self.latch_message(status))
            self._guard()
            if not status.moving.any():
                return status
            if self.clock() > deadline:
                self.hold()
                moving = [self.edges[i].name for i in np.flatnonzero(status.moving)]
                raise GuardTripped(f"edges {', '.join(moving)} still moving after {timeout:.3g} s: told to hold")
            self.sleep(poll)

    def latch_message(self, status: Status) -> str:
        stalled = [self.edges[i].name for i in np.flatnonzero(status.faults)]
        text = f"firmware {status.state}: latched {', '.join(status.latches) or '-'}"
        text += f"; stalled: {', '.join(stalled)}" if stalled else ""
        return text + (f"; {self.notice}" if self.notice else " (clear() to go on)")

    def _guard(self) -> None:
        """The over-tension / stall guard of spool edges, from motor current; holds before raising."""
        if not any(isinstance(e, SpoolMotorEdge) for e in self.edges):
            return
        currents = self._reading("CUR")[1]
        try:
            for edge, current in zip(self.edges, currents):
                edge.check(current)
        except GuardTripped:
            self.hold()
            raise

    def hold(self) -> None:
        """Stop every actuator where it is (no latch)."""
        self.link.request("HOLD")

    def estop(self) -> None:
        """Emergency stop: motion stops and stays refused until `clear()`."""
        self.link.request("ESTOP")

    def clear(self) -> None:
        """Clear every latch (ESTOP, WDOG, FAULT, RESET); never retried by the link. A person's
        decision (`tenslab estop --clear`): tenslab itself only ever uses `clear_latches`."""
        self.link.request("CLEAR")

    @property
    def conditional_clear(self) -> bool:
        """The firmware has `CLEAR <latches> <estops>` (HELLO rev=2 or later)."""
        try:
            return int(self.link.hello.get("rev", 1)) >= protocol.CONDITIONAL_CLEAR_REVISION
        except ValueError:
            return False

    def no_conditional_clear_text(self) -> str:
        url = getattr(self.link, "url", None) or "URL"
        return (f"firmware {self.handshake.firmware} ({self.handshake.serial}) lacks the conditional clear "
                f"(protocol v1 revision {protocol.CONDITIONAL_CLEAR_REVISION}), so tenslab clears nothing on its "
                f"own: a person clears with `tenslab estop --port {url} --clear`")

    def clear_latches(self, latches, estops: int | None, *, retries: int | None = None) -> tuple[str, ...]:
        """Clear `latches` only if the firmware's ESTOP count is still `estops` (what the caller
        read in STAT): a compare-and-clear in the firmware, so a stop that came after that read
        is never cleared. The latches still set. StaleClear when a stop came (it stays latched),
        NoConditionalClear when the firmware lacks the form (nothing sent)."""
        if not self.conditional_clear or estops is None:
            raise NoConditionalClear(self.no_conditional_clear_text())
        try:
            reply = self.link.request("CLEAR", ",".join(latches), estops, retries=retries)
        except FirmwareError as exc:
            if exc.code != protocol.Err.STALE:
                raise
            url = getattr(self.link, "url", None) or "URL"
            raise StaleClear(f"an emergency stop arrived while tenslab was clearing {','.join(latches)} (the "
                             f"firmware's ESTOP count was {estops}; now {exc.detail}): nothing was cleared and "
                             f"the stop stays latched; a person clears it with `tenslab estop --port {url} "
                             f"--clear`") from None
        latch = reply.fields.get("latch", protocol.NO_VALUE)
        return () if latch == protocol.NO_VALUE else tuple(latch.split(","))

    # -- readings ----------------------------------------------------------------------
    def _reading(self, verb: str) -> tuple[int, np.ndarray]:
        reply = self.link.request(verb)
        if len(reply.values) != len(self.edges):
            raise LinkError(f"{verb} reply has {len(reply.values)} values for {len(self.edges)} channels")
        try:
            values = np.array([math.nan if v == protocol.NO_VALUE else float(v) for v in reply.values])
            return int(reply.fields["t"]), values
        except (KeyError, ValueError) as exc:
            raise DriverError(f"malformed {verb} reply {reply.frame}: {exc}") from None

    def positions(self) -> np.ndarray:
        """Present actuation, m (POS through the calibrations)."""
        units = self._reading("POS")[1]
        return np.array([e.to_metres(u) for e, u in zip(self.edges, units)])

    def present_actuation(self) -> np.ndarray:
        """Where the actuators are, m, within their ranges (sensor noise can read just outside):
        the start of a ramp, or a vector to change a few edges of."""
        lo, hi = np.array([e.range_m for e in self.edges]).T
        return np.clip(self.positions(), lo, hi)

    def status(self) -> Status:
        return read_status(self.link, len(self.edges))

    def imu(self) -> Imu | None:
        """The IMU's reading; None if the firmware has none (HELLO without imu=1: never asked)."""
        if not self.handshake.imu:
            return None
        reply = self.link.request("IMU")
        try:
            values = [int(v) for v in reply.values]
            if len(values) != 7:
                raise ValueError(f"{len(values)} values, not 7")
            return Imu(int(reply.fields["t"]), np.array(values[:4]) / protocol.QUATERNION_SCALE,
                       np.array(values[4:]) * protocol.ACCELERATION_UNIT)
        except (KeyError, ValueError) as exc:
            raise DriverError(f"malformed IMU reply {reply.frame}: {exc}") from None

    def measure(self) -> Measurement:
        """Positions, edge lengths, motor currents and tensions, the IMU (if fitted) and the status, in one call."""
        started = time.time()
        (t_pos, units), (t_len, lengths_um), (t_cur, currents) = (self._reading(v) for v in ("POS", "LEN", "CUR"))
        return Measurement(
            time=started, firmware_ms={"POS": t_pos, "LEN": t_len, "CUR": t_cur}, units=units,
            d=np.array([e.to_metres(u) for e, u in zip(self.edges, units)]), edge_lengths=lengths_um * 1e-6,
            currents_mA=currents, tensions=np.array([e.tension(c) for e, c in zip(self.edges, currents)]),
            status=self.status(), imu=self.imu())

    def settle_reading(self) -> tuple[np.ndarray, Status]:
        """Edge lengths (m, NaN where no sensor) and the status: what a settle poll needs, in
        two of measure()'s five requests (LEN, STAT). At 115200 baud measure() is ~690 bytes
        of wire (about 60 ms, 119 ms measured against the ATmega2560 image): more than a 50 ms
        poll; LEN and STAT are ~280 bytes (docs/protocol.md, "Wire time at 115200 baud")."""
        _, lengths_um = self._reading("LEN")
        return lengths_um * 1e-6, self.status()

    def close(self) -> None:
        self.link.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def connect(url: str, robot=None, calibrations=None, **link_options) -> RobotDriver:
    """A RobotDriver over a new Link to `url` (sim://..., socket://..., a device path)."""
    link = Link.open(url, own=link_options.pop("own", True), **link_options)  # a driver owns the port
    try:
        return RobotDriver(link, robot, calibrations)
    except BaseException:
        link.close()
        raise
