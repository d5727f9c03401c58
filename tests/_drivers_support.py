"""Shared by the driver tests: a fresh simulated robot per test, reached through real pyserial."""

import itertools
import urllib.parse

import pytest

import tenslab.sim

_counter = itertools.count()


def sim_url(robot: str = "six-rod", **options) -> str:
    """A sim:// URL no other test uses (name=...), so each test gets its own robot."""
    options.setdefault("name", f"t{next(_counter)}")
    return f"sim://{robot}?{urllib.parse.urlencode(options)}"


@pytest.fixture
def fresh_sims():
    yield
    tenslab.sim.discard_all()
