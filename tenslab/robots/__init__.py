"""Robot definitions (TOML data files) and the robot model.

    >>> from tenslab.robots import load_robot
    >>> robot = load_robot("six-rod")          # a shipped robot, or a path to a .toml file
"""

from __future__ import annotations

from pathlib import Path

from ..checks import show
from ..fileio import exists
from .errors import RobotFileError
from .model import Robot, load_robot_file

DATA = Path(__file__).parent / "data"


def shipped_robots() -> list[str]:
    return sorted(p.stem for p in DATA.glob("*.toml"))


def load_robot(name_or_path: str | Path) -> Robot:
    """A shipped robot by name ("six-rod", "twelve-rod") or a robot file by path."""
    text = str(name_or_path)
    if text in shipped_robots():
        return _load_shipped(text)
    path = Path(text)
    if path.suffix == ".toml" or exists(path):
        return load_robot_file(path)
    raise RobotFileError(f"unknown robot {show(text)}: not a shipped robot ({', '.join(shipped_robots())}) "
                         f"and no such file")


_CACHE: dict[str, Robot] = {}


def _load_shipped(name: str) -> Robot:
    if name not in _CACHE:
        _CACHE[name] = load_robot_file(DATA / f"{name}.toml")
    return _CACHE[name]


__all__ = ["Robot", "RobotFileError", "load_robot", "load_robot_file", "shipped_robots"]
