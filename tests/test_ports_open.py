"""tenslab opens sim:// itself (issue 22, item 12): pyserial's URL lookup turns an ImportError
inside a handler into "protocol 'sim' not known", hiding the cause."""

import sys

import pytest
import serial

from tenslab.drivers.ports import open_port, register_sim_handlers


def test_an_import_error_of_the_simulator_is_seen_as_itself(monkeypatch):
    monkeypatch.setitem(sys.modules, "tenslab.sim.protocol_sim", None)  # importing it now fails
    with pytest.raises(ImportError, match="tenslab.sim.protocol_sim"):
        open_port("sim://six-rod?name=ports-open")


def test_third_party_serial_for_url_still_reaches_the_simulator():
    register_sim_handlers()
    with serial.serial_for_url("sim://six-rod?name=ports-open-3rd", timeout=0.5) as port:
        port.write(b"$1 ESTOP\n")
        assert port.read_until(b"\n").startswith(b"$1 OK")
    with open_port("sim://six-rod?name=ports-open-3rd", timeout=0.5) as port:  # tenslab's way: the same robot
        port.write(b"$2 ESTOP\n")
        assert port.read_until(b"\n").startswith(b"$2 OK")
