"""Host side of the robot's serial link (wire protocol v1, docs/protocol.md).

    >>> from tenslab.drivers import connect
    >>> driver = connect("sim://six-rod?seed=1")       # or socket://127.0.0.1:7777, /dev/ttyACM0
    >>> driver.command(d, ramp_speed=0.02)             # m, m/s; limits checked before sending
    >>> m = driver.measure()                           # positions, edge lengths, currents, status

Layers: `codec` (bytes <-> frames, pure), `link` (requests, retries, heartbeat, reconnect),
`edges` (one channel: units <-> metres, limits, tension), `robot` (the whole robot).
"""

from .codec import BadFrame, Frame, FrameError
from .edges import ChannelInfo, LinearActuatorEdge, LinearCalibration, SpoolCalibration, SpoolMotorEdge
from .errors import DriverError, FirmwareError, GuardTripped, LengthOutOfRange, LinkDown, LinkError, LinkTimeout
from .link import Link, LinkStats, Reply
from .ports import list_ports, open_port, register_sim_handlers
from .robot import Handshake, Imu, Measurement, RobotDriver, Status, connect

__all__ = ["BadFrame", "ChannelInfo", "DriverError", "FirmwareError", "Frame", "FrameError", "GuardTripped",
           "Handshake", "LengthOutOfRange", "LinearActuatorEdge", "LinearCalibration", "Link", "LinkDown",
           "Imu", "LinkError", "LinkStats", "LinkTimeout", "Measurement", "Reply", "RobotDriver", "SpoolCalibration",
           "SpoolMotorEdge", "Status", "connect", "list_ports", "open_port", "register_sim_handlers"]
