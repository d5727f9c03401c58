"""pyserial URL handler for ``sim://ROBOT?options``: a port wired to an in-process simulated robot.

pyserial finds it through `serial.protocol_handler_packages` (tenslab.drivers.open_port
registers "tenslab.sim"); the options are those of `tenslab.sim.config.SimConfig`.
Modelled on pyserial's own protocol_loop.py.
"""

from __future__ import annotations

import time

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from .hub import Unplugged
from .registry import attach


class Serial(SerialBase):
    """A serial port whose far end is a `SimRobot` (found by URL in the registry)."""

    def open(self):
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.is_open:
            raise SerialException("Port is already open.")
        self._sim = attach(self.portstr)  # a bad URL raises TenslabError, naming the option
        try:
            self._connection = self._sim.connect()
        except Unplugged as exc:
            raise SerialException(f"could not open port {self.portstr}: {exc}") from None
        self.is_open = True

    def close(self):
        if self.is_open:
            self._sim.close(self._connection)
        self.is_open = False

    def _reconfigure_port(self):
        """Baud rate, parity and the like mean nothing to a simulated wire."""

    def _call(self, method, *args):
        if not self.is_open:
            raise PortNotOpenError()
        try:
            return method(self._connection, *args)
        except Unplugged as exc:
            raise SerialException(f"{self.portstr}: {exc}") from None

    @property
    def in_waiting(self):
        return self._call(self._sim.waiting)

    def read(self, size=1):
        """Up to `size` bytes, returning when `size` arrived or the timeout expired."""
        timeout = self._timeout
        deadline = None if timeout is None else time.monotonic() + timeout
        data = bytearray()
        while len(data) < size:
            left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            chunk = self._call(self._sim.read, size - len(data), left)
            data += chunk
            if not chunk and left is not None and left <= 0:
                break
        return bytes(data)

    def write(self, data):
        data = bytes(data)
        self._call(self._sim.write, data)
        return len(data)

    def reset_input_buffer(self):
        self._call(self._sim.discard_input)

    def reset_output_buffer(self):
        """Writes reach the firmware at once: nothing is ever waiting to go out."""

    @property
    def out_waiting(self):
        return 0

    def cancel_read(self):
        """Reads end by their timeout."""

    def _update_break_state(self):
        pass

    def _update_rts_state(self):
        pass

    def _update_dtr_state(self):
        pass

    @property
    def cts(self):
        return True

    @property
    def dsr(self):
        return True

    @property
    def ri(self):
        return False

    @property
    def cd(self):
        return True
