"""Shared fixtures: the shipped robots and the paper's data (../shared/paper, as CI has it)."""

import csv
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "paper"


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
