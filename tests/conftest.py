"""Shared fixtures: the shipped robots and the paper's data.

Table 3 is read from the package's own copy (tenslab/experiments/data); the paper's derived
topologies, which the package does not ship, are kept in tests/data (copied unchanged from
the project's paper folder), so a clone alone runs every test.
"""

import csv
import os
from pathlib import Path

import pytest

from tenslab.experiments import DATA as SHIPPED

TEST_DATA = Path(__file__).resolve().parent / "data"
# where `note` keeps the numbers tests measure (also printed: shown with `pytest -s`)
DIAGNOSTICS = Path(os.environ.get("TENSLAB_TEST_DIAGNOSTICS",
                                  Path(__file__).resolve().parents[1] / ".pytest_cache" / "tenslab-diagnostics.txt"))
SHIPPED_CSV = {"table3_edge_lengths.csv": SHIPPED / "table3-edge-lengths.csv"}


def paper_path(name: str) -> Path:
    """One of the paper's data files by its name in the paper folder (e.g. table3_edge_lengths.csv)."""
    return SHIPPED_CSV.get(name, TEST_DATA / name)


def pytest_configure(config):
    """Port owner locks and the served robot's boot counter in folders of this test session
    only (children inherit them), not the user's."""
    import os
    import tempfile
    root = tempfile.mkdtemp(prefix="tenslab-tests-")
    _ROOT.append(root)
    os.environ["XDG_RUNTIME_DIR"] = os.path.join(root, "run")
    os.environ["TENSLAB_STATE_DIR"] = os.path.join(root, "state")
    os.makedirs(os.environ["XDG_RUNTIME_DIR"], mode=0o700)


@pytest.fixture(autouse=True)
def _own_state_dir(monkeypatch):
    """A state folder per test: a sim:// robot keeps its latches there between processes (as a
    powered robot does), so a stop one test latched must not meet another test's robot of the
    same seed."""
    import tempfile
    monkeypatch.setenv("TENSLAB_STATE_DIR", tempfile.mkdtemp(prefix="state-", dir=_ROOT[0]))


_ROOT: list[str] = []


def paper_csv(name: str) -> list[dict]:
    with open(paper_path(name), newline="") as f:
        return list(csv.DictReader(f))


def note(text: str) -> None:
    """A number the acceptance asks to see: printed (`pytest -s` shows it, a failure report
    holds it) and appended to DIAGNOSTICS, so `pytest -q` stays quiet."""
    print(text)
    DIAGNOSTICS.parent.mkdir(parents=True, exist_ok=True)
    with open(DIAGNOSTICS, "a") as f:
        f.write(text + "\n")


@pytest.fixture(scope="session")
def six():
    from tenslab.robots import load_robot
    return load_robot("six-rod")


@pytest.fixture(scope="session")
def twelve():
    from tenslab.robots import load_robot
    return load_robot("twelve-rod")


@pytest.fixture(autouse=True)
def _signal_handlers_restored(request):
    """A test that leaves SIGINT or SIGTERM handled otherwise breaks every later Ctrl-C test
    (`_thread.interrupt_main` does nothing under SIG_IGN), so the one that changed it fails."""
    import signal
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    changed = {signal.Signals(s).name: signal.getsignal(s) for s, h in before.items() if signal.getsignal(s) is not h}
    for s, h in before.items():
        signal.signal(s, h)
    assert not changed, f"{request.node.nodeid} left signal handlers changed: {changed}"
