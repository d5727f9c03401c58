"""Shared fixtures: the shipped robots and the paper's data (../shared/paper, as CI has it)."""

import csv
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "paper"


def pytest_configure(config):
    """Port owner locks and the served robot's boot counter in folders of this test session
    only (children inherit them), not the user's."""
    import os
    import tempfile
    root = tempfile.mkdtemp(prefix="tenslab-tests-")
    os.environ["XDG_RUNTIME_DIR"] = os.path.join(root, "run")
    os.environ["TENSLAB_STATE_DIR"] = os.path.join(root, "state")
    os.makedirs(os.environ["XDG_RUNTIME_DIR"], mode=0o700)


def paper_csv(name: str) -> list[dict]:
    with open(SHARED / name, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="session")
def six():
    from tenslab.robots import load_robot
    return load_robot("six-rod")


@pytest.fixture(scope="session")
def twelve():
    from tenslab.robots import load_robot
    return load_robot("twelve-rod")
