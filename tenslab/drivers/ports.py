"""Opening ports: any pyserial URL or device path, plus tenslab's own ``sim://`` handler.

pyserial looks URL schemes up in `serial.protocol_handler_packages` (a package holding a
module ``protocol_<scheme>`` with a class ``Serial``); adding "tenslab.sim" there makes
``sim://six-rod?seed=1`` reach the simulated firmware in-process. Only the package name is
registered: nothing of the simulator is imported until a sim:// URL is opened. `open_port`
opens sim:// by its class (so an error importing the simulator is seen as itself).
"""

from __future__ import annotations

import serial

from ..portowner import SIM_HANDLERS, check_url  # noqa: F401 (check_url: part of this module's API)


def register_sim_handlers() -> None:
    if SIM_HANDLERS not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(SIM_HANDLERS)


def open_port(url: str, *, baudrate: int = 115200, timeout: float = 0.01):
    """An open pyserial port for `url` (sim://..., socket://host:port, /dev/ttyUSB0, COM3, ...).

    sim:// is opened here by its class, not through pyserial's lookup: serial_for_url takes an
    ImportError inside the handler (a missing dependency of the simulator) for "protocol 'sim'
    not known" and drops the real cause. The registration stays for other code calling
    serial_for_url("sim://...") itself."""
    register_sim_handlers()
    if url.lower().startswith("sim://"):
        from ..sim.protocol_sim import Serial
        port = Serial(None, baudrate=baudrate, timeout=timeout)
        port.port = url
        port.open()
        return port
    return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout)


def list_ports() -> list[dict]:
    """The serial ports of this machine: device, description, hardware id."""
    from serial.tools import list_ports as lp
    return [{"device": p.device, "description": p.description, "hwid": p.hwid}
            for p in sorted(lp.comports(), key=lambda p: p.device)]
