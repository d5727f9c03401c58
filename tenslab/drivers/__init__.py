"""Host side of the robot's serial link (wire protocol v1, docs/protocol.md).

    >>> from tenslab.drivers import connect
    >>> driver = connect("sim://six-rod?seed=1")       # or socket://127.0.0.1:7777, /dev/ttyACM0
    >>> driver.command(d, ramp_speed=0.02)             # m, m/s; limits checked before sending
    >>> m = driver.measure()                           # positions, edge lengths, currents, status

Layers: `codec` (bytes <-> frames, pure), `link` (requests, retries, heartbeat, reconnect),
`edges` (one channel: units <-> metres, limits, tension), `robot` (the whole robot).
"""

from .._lazy import lazy_exports

# imported on first use: `tenslab estop` going to a robot past a frozen owner needs the link
# alone, not numpy (edges, robot)
_EXPORTS = {
    "BadFrame": ".codec", "Frame": ".codec", "FrameError": ".codec",
    "ChannelInfo": ".edges", "LinearActuatorEdge": ".edges", "LinearCalibration": ".edges",
    "SpoolCalibration": ".edges", "SpoolMotorEdge": ".edges",
    "DriverError": ".errors", "FirmwareError": ".errors", "GuardTripped": ".errors", "LengthOutOfRange": ".errors",
    "LinkDown": ".errors", "LinkError": ".errors", "LinkTimeout": ".errors",
    "Link": ".link", "LinkStats": ".link", "Reply": ".link",
    "list_ports": ".ports", "open_port": ".ports", "register_sim_handlers": ".ports",
    "Handshake": ".robot", "Imu": ".robot", "Measurement": ".robot", "RobotDriver": ".robot", "Status": ".robot",
    "connect": ".robot",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
__all__ = sorted(_EXPORTS)
