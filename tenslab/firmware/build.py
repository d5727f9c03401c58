"""Build the C reference firmware's native target for a robot, cached and locked.

    path = build("six-rod")                  # .../tenslab/firmware/native-<hash>/tenslab-fw
    path = build("six-rod", sanitize=True)   # the same under ASan+UBSan (tenslab-fw-asan)

The firmware's sources are ``firmware/`` next to the ``tenslab`` package (a clone of the
repository); gcc and make are needed. Each robot header (tenslab.firmware.config) gets its
own folder under the cache (``$XDG_CACHE_HOME/tenslab/firmware``, else
``~/.cache/tenslab/firmware``), named by target and the header's hash; make rebuilds there
when a source changed. An fcntl lock per folder lets concurrent processes (pytest-xdist
workers) build the same robot without racing: the second waits and finds it built.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

from ..errors import TenslabError
from .config import header

TARGETS = ("native",)
BINARY = {False: "tenslab-fw", True: "tenslab-fw-asan"}


def firmware_dir() -> Path:
    """The firmware/ folder of the clone this tenslab package runs from."""
    here = Path(__file__).resolve().parent.parent.parent / "firmware"
    if not (here / "Makefile").is_file() or not (here / "src" / "hal.h").is_file():
        raise TenslabError(f"firmware sources not found at {here}: the native firmware builds from a clone of the "
                           "tenslab repository (firmware/ next to the tenslab package)")
    return here


def cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "tenslab" / "firmware"


def _tools() -> None:
    for tool in ("make", "gcc"):
        if shutil.which(tool) is None:
            raise TenslabError(f"building the native firmware needs {tool} on PATH (install gcc and make, "
                               "e.g. apt-get install build-essential)")


def build(robot, *, target: str = "native", sanitize: bool = False, cache_dir: str | Path | None = None,
          **header_options) -> Path:
    """The firmware binary for `robot` (a Robot or name), built if needed; header_options go to
    tenslab.firmware.config.header (speed, seed, watchdog_ms, watchdog_action, ...)."""
    if target not in TARGETS:
        raise TenslabError(f"firmware target {target!r}: known targets are {', '.join(TARGETS)}")
    text = header(robot, **header_options)
    source = firmware_dir()
    _tools()
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = Path(cache_dir) if cache_dir is not None else cache_root()
    folder = folder / f"{target}-{digest}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TenslabError(f"firmware cache {folder}: cannot create it ({exc.strerror})") from None
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        robot_h = folder / "robot.h"
        if not robot_h.is_file() or robot_h.read_text() != text:
            tmp = folder / "robot.h.tmp"
            tmp.write_text(text)
            tmp.replace(robot_h)
        goal = "native-asan" if sanitize else "native"
        proc = subprocess.run(["make", "-C", str(source), goal, f"ROBOT_HEADER={robot_h}", f"BUILD={folder}"],
                              capture_output=True, text=True)
        if proc.returncode:
            lines = (proc.stderr or proc.stdout).strip().splitlines() or ["(no output)"]
            raise TenslabError(f"firmware build failed (make {goal} in {source}, exit {proc.returncode}): {lines[-1]}")
    binary = folder / BINARY[sanitize]
    if not binary.is_file():
        raise TenslabError(f"firmware build left no {binary}")
    return binary


def main(argv=None) -> int:
    """python -m tenslab.firmware.build ROBOT [--asan]: build and print the binary's path."""
    args = list(sys.argv[1:] if argv is None else argv)
    sanitize = "--asan" in args
    args = [a for a in args if a != "--asan"]
    if len(args) != 1:
        print("usage: python -m tenslab.firmware.build ROBOT [--asan]", file=sys.stderr)
        return 2
    try:
        print(build(args[0], sanitize=sanitize))
    except TenslabError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
