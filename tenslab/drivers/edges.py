"""Edge drivers: one firmware channel each, in metres on the host side and firmware units on the wire.

* `LinearActuatorEdge`: the actuator's length d (stroke 20-30 cm by default). The firmware
  reports the actuator's own position sensor in micrometres ("um"); `LinearCalibration`
  maps those units to the true length: d = offset + metres_per_unit * units.
* `SpoolMotorEdge`: the free string length d (8-16 cm by default). The firmware counts
  encoder steps ("cnt"); `SpoolCalibration` maps them through the spool radius and zero:
  d = zero_m + 2 pi radius_m * counts / counts_per_rev; the string tension follows from the
  motor current: T = newton_per_mA * (current - current_offset_mA) (the holding torque
  carries the tension on the spool's radius). A tension guard stops motion above max_tension_N.

Host-side limits: `to_units` raises LengthOutOfRange for a length outside the edge's range
(its `limits`, within what the firmware's channel limits mean through the calibration)
before anything is sent. Calibration and limits are validated when they are set.
"""

from __future__ import annotations

import dataclasses
import math

from .errors import DriverError, GuardTripped, LengthOutOfRange

LINEAR_STROKE_M = (0.20, 0.30)  # docs/paper.md: actuator length 20..30 cm
SPOOL_RANGE_M = (0.08, 0.16)  # docs/paper.md: string length 8..16 cm
# Nominal spool-motor constants: what a channel means before it is calibrated. The simulated
# firmware is built on the same values (with hidden deviations), so an uncalibrated host is
# a few millimetres and a few percent off, as with a real robot.
NOMINAL_SPOOL_RADIUS_M = 0.010
NOMINAL_COUNTS_PER_REV = 4096
NOMINAL_NEWTON_PER_MA = 0.1
NOMINAL_CURRENT_OFFSET_MA = 20.0
DEFAULT_MAX_TENSION_N = 80.0  # above any equilibrium of the paper's twelve-rod (~60 N at 8 cm strings)

KINDS = ("lin", "spool")
UNITS = {"lin": "um", "spool": "cnt"}


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise DriverError(f"{name} must be a positive finite number, not {value!r}")
    return value


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise DriverError(f"{name} must be a finite number, not {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class ChannelInfo:
    """One channel of the handshake (CHAN reply): kind, limits and speed in firmware units."""

    index: int
    kind: str  # "lin" | "spool"
    lo: int  # limits the firmware enforces, firmware units
    hi: int
    speed: int  # largest speed, units per second
    edge: str | None = None  # the edge's name, if the firmware knows it
    length_sensor: bool = False  # an edge-length sensor is fitted
    counts_per_rev: int | None = None  # spool only: encoder counts per spool turn
    radius_m: float | None = None  # spool only: nominal spool radius
    zero_m: float | None = None  # spool only: nominal string length at count 0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise DriverError(f"channel {self.index}: unknown kind {self.kind!r} (known: {', '.join(KINDS)})")
        if not self.lo < self.hi or self.speed <= 0:
            raise DriverError(f"channel {self.index}: limits [{self.lo}, {self.hi}] or speed {self.speed} make no sense")
        if self.kind == "spool" and None in (self.counts_per_rev, self.radius_m, self.zero_m):
            raise DriverError(f"channel {self.index}: a spool channel needs cpr, rad and zero")

    @property
    def unit(self) -> str:
        return UNITS[self.kind]

    def to_fields(self) -> list[str]:
        """The CHAN reply's fields (integer units: lengths in um)."""
        out = [f"ch={self.index}", f"kind={self.kind}", f"unit={self.unit}", f"min={self.lo}", f"max={self.hi}",
               f"speed={self.speed}", f"len={int(self.length_sensor)}"]
        if self.kind == "spool":
            out += [f"cpr={self.counts_per_rev}", f"rad={round(self.radius_m * 1e6)}", f"zero={round(self.zero_m * 1e6)}"]
        if self.edge:
            out.append(f"edge={self.edge}")
        return out

    @classmethod
    def from_fields(cls, fields: dict) -> "ChannelInfo":
        try:
            spool = fields.get("kind") == "spool"
            return cls(index=int(fields["ch"]), kind=fields["kind"], lo=int(fields["min"]), hi=int(fields["max"]),
                       speed=int(fields["speed"]), edge=fields.get("edge"), length_sensor=fields.get("len") == "1",
                       counts_per_rev=int(fields["cpr"]) if spool else None,
                       radius_m=int(fields["rad"]) * 1e-6 if spool else None,
                       zero_m=int(fields["zero"]) * 1e-6 if spool else None)
        except (KeyError, ValueError) as exc:
            raise DriverError(f"malformed CHAN reply {fields}: {exc}") from None


@dataclasses.dataclass(frozen=True)
class LinearCalibration:
    """Actuator length d = offset_m + metres_per_unit * units."""

    metres_per_unit: float = 1e-6
    offset_m: float = 0.0

    def __post_init__(self):
        _positive("metres_per_unit", self.metres_per_unit)
        _finite("offset_m", self.offset_m)

    def metres(self, units: float) -> float:
        return self.offset_m + self.metres_per_unit * units

    def units(self, metres: float) -> float:
        return (metres - self.offset_m) / self.metres_per_unit

    @classmethod
    def nominal(cls, channel: ChannelInfo) -> "LinearCalibration":
        return cls()


@dataclasses.dataclass(frozen=True)
class SpoolCalibration:
    """String length d = zero_m + 2 pi radius_m * counts / counts_per_rev; tension from current."""

    radius_m: float = NOMINAL_SPOOL_RADIUS_M
    zero_m: float = SPOOL_RANGE_M[0]
    counts_per_rev: int = NOMINAL_COUNTS_PER_REV
    newton_per_mA: float = NOMINAL_NEWTON_PER_MA
    current_offset_mA: float = NOMINAL_CURRENT_OFFSET_MA

    def __post_init__(self):
        _positive("radius_m", self.radius_m)
        _finite("zero_m", self.zero_m)
        _positive("counts_per_rev", self.counts_per_rev)
        _positive("newton_per_mA", self.newton_per_mA)
        _finite("current_offset_mA", self.current_offset_mA)

    @property
    def metres_per_count(self) -> float:
        return 2.0 * math.pi * self.radius_m / self.counts_per_rev

    def metres(self, counts: float) -> float:
        return self.zero_m + self.metres_per_count * counts

    def angle_rad(self, counts: float) -> float:
        """The spool's angle from its zero: the string paid out is radius x angle."""
        return 2.0 * math.pi * counts / self.counts_per_rev

    def units(self, metres: float) -> float:
        return (metres - self.zero_m) / self.metres_per_count

    def tension(self, current_mA: float) -> float:
        return max(0.0, self.newton_per_mA * (current_mA - self.current_offset_mA))

    @classmethod
    def nominal(cls, channel: ChannelInfo) -> "SpoolCalibration":
        return cls(radius_m=channel.radius_m, zero_m=channel.zero_m, counts_per_rev=channel.counts_per_rev)


class _Edge:
    """What both edge kinds share: units <-> metres, validated limits, commands over a link."""

    kind = ""
    calibration_type: type = LinearCalibration
    default_limits: tuple[float, float] = LINEAR_STROKE_M

    def __init__(self, channel: ChannelInfo, calibration=None, *, limits=None, link=None, name=None):
        if channel.kind != self.kind:
            raise DriverError(f"channel {channel.index} is a {channel.kind!r} channel, not {self.kind!r}")
        self.channel = channel
        self.name = name or channel.edge or f"channel {channel.index}"
        self.calibration = calibration if calibration is not None else self.calibration_type.nominal(channel)
        self.limits = self.default_limits if limits is None else limits
        self.link = link

    # -- validated properties ----------------------------------------------------------
    @property
    def calibration(self):
        return self._calibration

    @calibration.setter
    def calibration(self, value):
        if not isinstance(value, self.calibration_type):
            raise DriverError(f"edge {self.name}: calibration must be a {self.calibration_type.__name__}, "
                              f"not {type(value).__name__}")
        self._calibration = value

    @property
    def limits(self) -> tuple[float, float]:
        """The range the host allows, m (further narrowed by the firmware's limits: `range_m`)."""
        return self._limits

    @limits.setter
    def limits(self, value):
        lo, hi = (_finite("limit", v) for v in value)
        if not lo < hi:
            raise DriverError(f"edge {self.name}: limits must be (min, max) with min < max, not {value!r}")
        self._limits = (lo, hi)

    @property
    def range_m(self) -> tuple[float, float]:
        """Lengths this edge may be commanded to: its limits within the firmware's, m."""
        ends = sorted((self.to_metres(self.channel.lo), self.to_metres(self.channel.hi)))
        return max(self._limits[0], ends[0]), min(self._limits[1], ends[1])

    # -- conversions -------------------------------------------------------------------
    def to_metres(self, units: float) -> float:
        return self._calibration.metres(units)

    def to_units(self, metres: float) -> int:
        """Firmware units for a length; LengthOutOfRange (nothing sent) outside `range_m`."""
        metres = float(metres)
        lo, hi = self.range_m
        # A firmware limit is a whole number of units (encoder counts, um): a length within half
        # a unit of it is that limit (16 cm on a spool whose last count is 15.9997 cm).
        half_unit = 0.5 * abs(self.to_metres(1) - self.to_metres(0)) + 1e-12
        if not (math.isfinite(metres) and lo - half_unit <= metres <= hi + half_unit):
            raise LengthOutOfRange(f"edge {self.name}: {metres * 100:.6g} cm is outside its calibrated range "
                                   f"[{lo * 100:.6g}, {hi * 100:.6g}] cm")
        units = round(self._calibration.units(metres))
        return min(max(units, self.channel.lo), self.channel.hi)  # rounding never leaves the firmware's range

    @property
    def speed_m_s(self) -> float:
        """The channel's largest speed, m/s."""
        return abs(self.to_metres(self.channel.speed) - self.to_metres(0))

    def tension(self, current_mA: float) -> float:
        """String tension from motor current, N (NaN where the edge has no estimate)."""
        return math.nan

    def check(self, current_mA: float) -> None:
        """Raise GuardTripped if the motor current says the edge is overloaded."""

    # -- commands over the link (PyMeasure-style properties) ----------------------------
    @property
    def position(self) -> float:
        """The actuator's present length, m (reads POS)."""
        return self.to_metres(int(self._link().request("POS").values[self.channel.index]))

    @property
    def target(self) -> float | None:
        """The last length commanded through this edge, m (None if none)."""
        return getattr(self, "_target", None)

    @target.setter
    def target(self, metres: float) -> None:
        units = self.to_units(metres)  # validate before anything is sent
        self._link().request("SET", self.channel.index, units)
        self._target = float(metres)

    def _link(self):
        if self.link is None:
            raise DriverError(f"edge {self.name} has no link to command")
        return self.link

    def __repr__(self) -> str:
        lo, hi = self.range_m
        return f"<{type(self).__name__} {self.name} ch{self.channel.index} [{lo * 100:.4g}, {hi * 100:.4g}] cm>"


class LinearActuatorEdge(_Edge):
    """A linear actuator between two cords (six-rod): d is the actuator's length."""

    kind = "lin"
    calibration_type = LinearCalibration
    default_limits = LINEAR_STROKE_M


class SpoolMotorEdge(_Edge):
    """A spooled string in series with a spring (twelve-rod): d is the free string length."""

    kind = "spool"
    calibration_type = SpoolCalibration
    default_limits = SPOOL_RANGE_M

    def __init__(self, channel: ChannelInfo, calibration=None, *, limits=None, link=None, name=None,
                 max_tension_N: float = DEFAULT_MAX_TENSION_N):
        super().__init__(channel, calibration, limits=limits, link=link, name=name)
        self.max_tension_N = max_tension_N

    @property
    def max_tension_N(self) -> float:
        return self._max_tension

    @max_tension_N.setter
    def max_tension_N(self, value: float) -> None:
        self._max_tension = _positive("max_tension_N", value)

    def tension(self, current_mA: float) -> float:
        return self._calibration.tension(current_mA)

    def check(self, current_mA: float) -> None:
        tension = self.tension(current_mA)
        if tension > self._max_tension:
            raise GuardTripped(f"edge {self.name}: tension {tension:.1f} N (motor current {current_mA:.0f} mA) "
                               f"is above its limit {self._max_tension:.1f} N: stalled or over-tensioned")


EDGE_TYPES = {"lin": LinearActuatorEdge, "spool": SpoolMotorEdge}


def edge_for(channel: ChannelInfo, calibration=None, **kwargs) -> _Edge:
    return EDGE_TYPES[channel.kind](channel, calibration, **kwargs)
