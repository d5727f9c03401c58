"""tenslab opens sim:// itself (issue 22, item 12): pyserial's URL lookup turns an ImportError
inside a handler into "protocol 'sim' not known", hiding the cause."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import serial

from tenslab.drivers.ports import open_port, register_sim_handlers

ROOT = Path(__file__).resolve().parents[1]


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


def _open_with_a_module_unimportable(module: str, how: str) -> subprocess.CompletedProcess:
    """A fresh process where `module` cannot be imported opens sim:// `how`; prints the error."""
    code = (f"import sys; sys.modules[{module!r}] = None\n"  # `import module` now raises ImportError
            "import serial\n"
            "from tenslab.drivers import Link, register_sim_handlers\n"
            "register_sim_handlers()\n"
            "try:\n"
            f"    {how}\n"
            "except BaseException as exc:\n"
            "    print(type(exc).__name__, exc)\n")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.parametrize("module", ["numba", "tenslab.sim.registry"])
def test_with_the_simulator_unimportable_link_open_says_why(module):
    """The issue's case (numba, which the twin's solver needs) and a module the simulator's port
    imports at once: Link.open("sim://six-rod") names the module that failed."""
    ours = _open_with_a_module_unimportable(module, "Link.open('sim://six-rod?name=ports-broken')")
    assert module in ours.stdout and "not known" not in ours.stdout, ours.stdout + ours.stderr
    assert ours.stdout.startswith(("ModuleNotFoundError", "ImportError")), ours.stdout


def test_pyserials_lookup_would_hide_it():
    """Why tenslab does not open sim:// through serial_for_url: the same break there is only
    'protocol not known' (were this to change, the explicit open would still be right)."""
    theirs = _open_with_a_module_unimportable("tenslab.sim.registry",
                                              "serial.serial_for_url('sim://six-rod?name=ports-broken')")
    assert "protocol 'sim' not known" in theirs.stdout and "registry" not in theirs.stdout, theirs.stdout


def test_the_url_check_and_the_registration_live_in_the_ports_module_and_import_no_pyserial():
    """check_url is the ports module's (not the lock file's), and checking a URL imports neither
    pyserial nor the simulator: `tenslab estop` checks its --port with it before anything else."""
    from tenslab import portowner
    assert not hasattr(portowner, "check_url") and not hasattr(portowner, "SIM_HANDLERS")
    code = ("import sys\n"
            "from tenslab.drivers.ports import check_url\n"
            "for url in ('sim://six-rod', 'socket://127.0.0.1:7777', '/dev/ttyACM0'):\n"
            "    check_url(url)\n"
            "print(sorted(m for m in ('serial', 'numpy', 'tenslab.sim') if m in sys.modules))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.stdout.strip() == "[]", done.stdout + done.stderr
