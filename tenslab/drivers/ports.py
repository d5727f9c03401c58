"""Opening ports: any pyserial URL or device path, and tenslab's own ``sim://`` robots.

`open_port` opens ``sim://six-rod?seed=1`` by the simulator's port class (tenslab.sim's
protocol_sim), imported only then: an error importing the simulator (a missing dependency)
is seen as itself. pyserial's own lookup, `serial_for_url`, would take that ImportError for
"protocol 'sim' not known" and drop the cause, so tenslab never opens sim:// through it.

For other code calling ``serial.serial_for_url("sim://...")`` itself, `register_sim_handlers`
(run by ``import tenslab.sim``) adds "tenslab.sim" to pyserial's handler packages, where
pyserial finds a module ``protocol_<scheme>`` with a class ``Serial``.

`check_url` refuses a URL no port can be opened for before anything is made for it. It and
this module import pyserial only when they need it: `tenslab estop` checks its --port here
before it asks the port's owner to stop, and must start fast.
"""

from __future__ import annotations

import urllib.parse

from ..errors import TenslabError

SIM_HANDLERS = "tenslab.sim"  # the package holding pyserial's protocol_sim, for serial_for_url users
SIM_SCHEME = "sim"
# pyserial's own URL schemes: known without importing pyserial
PYSERIAL_SCHEMES = ("socket", "loop", "rfc2217", "spy", "hwgrep", "alt", "cp2110")


def check_url(url: str) -> None:
    """TenslabError (one line) for a port URL pyserial cannot open: an unknown scheme (a typo
    like sokcet://) is caught before anything is created for it."""
    if "://" not in url:
        return  # a device path (/dev/ttyACM0, COM3)
    parts = urllib.parse.urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme == SIM_SCHEME:
        return  # ours, opened by open_port: known without importing the simulator
    try:
        parts.port  # noqa: B018 (urllib checks the number: pyserial would raise a bare ValueError)
    except ValueError:
        raise TenslabError(f"port {url!r}: {parts.netloc.rpartition(':')[2]!r} is not a TCP port "
                           f"(0 .. 65535)") from None
    if scheme in PYSERIAL_SCHEMES:
        return
    import importlib.util

    import serial  # (here: the estop path need not import pyserial before it asks the owner)
    for package in serial.protocol_handler_packages:
        if package == SIM_HANDLERS:
            continue
        try:
            if importlib.util.find_spec(f"{package}.protocol_{scheme}") is not None:
                return
        except (ImportError, ValueError):
            continue
    raise TenslabError(f"port {url!r}: unknown URL scheme '{scheme}://'; use a device (/dev/ttyACM0), "
                       f"sim://six-rod, socket://127.0.0.1:PORT (tenslab sim serve) or another pyserial URL "
                       f"(rfc2217://, loop://)")


def register_sim_handlers() -> None:
    """Let `serial.serial_for_url` find sim:// (for code outside tenslab; tenslab opens it itself)."""
    import serial
    if SIM_HANDLERS not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(SIM_HANDLERS)


def open_port(url: str, *, baudrate: int = 115200, timeout: float = 0.01):
    """An open pyserial port for `url` (sim://..., socket://host:port, /dev/ttyUSB0, COM3, ...).

    sim:// is opened here by its class, not through pyserial's lookup (see the module's docstring)."""
    if urllib.parse.urlsplit(url).scheme.lower() == SIM_SCHEME:
        from ..sim.protocol_sim import Serial
        port = Serial(None, baudrate=baudrate, timeout=timeout)
        port.port = url
        port.open()
        return port
    import serial
    return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout)


def list_ports() -> list[dict]:
    """The serial ports of this machine: device, description, hardware id."""
    from serial.tools import list_ports as lp
    return [{"device": p.device, "description": p.description, "hwid": p.hwid}
            for p in sorted(lp.comports(), key=lambda p: p.device)]
