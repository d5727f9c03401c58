"""Opening ports: any pyserial URL or device path, plus tenslab's own ``sim://`` handler.

pyserial looks URL schemes up in `serial.protocol_handler_packages` (a package holding a
module ``protocol_<scheme>`` with a class ``Serial``); adding "tenslab.sim" there makes
``sim://six-rod?seed=1`` reach the simulated firmware in-process. Only the package name is
registered: nothing of the simulator is imported until a sim:// URL is opened.
"""

from __future__ import annotations

import importlib.util

import serial

SIM_HANDLERS = "tenslab.sim"


def register_sim_handlers() -> None:
    if SIM_HANDLERS not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(SIM_HANDLERS)


def check_url(url: str) -> None:
    """TenslabError (one line) for a port URL pyserial cannot open: an unknown scheme (a typo
    like sokcet://) is caught before anything is created for it."""
    import urllib.parse
    from ..errors import TenslabError
    if "://" not in url:
        return  # a device path (/dev/ttyACM0, COM3)
    scheme = urllib.parse.urlsplit(url).scheme.lower()
    if scheme == "sim":
        return  # ours (SIM_HANDLERS); looked up without importing the simulator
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


def open_port(url: str, *, baudrate: int = 115200, timeout: float = 0.01):
    """An open pyserial port for `url` (sim://..., socket://host:port, /dev/ttyUSB0, COM3, ...)."""
    register_sim_handlers()
    return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout)


def list_ports() -> list[dict]:
    """The serial ports of this machine: device, description, hardware id."""
    from serial.tools import list_ports as lp
    return [{"device": p.device, "description": p.description, "hwid": p.hwid}
            for p in sorted(lp.comports(), key=lambda p: p.device)]
