import pytest

from tenslab.robots import load_robot


@pytest.fixture(scope="session")
def six():
    return load_robot("six-rod")


@pytest.fixture(scope="session")
def twelve():
    return load_robot("twelve-rod")
