"""Build the C reference firmware for a robot, cached and locked.

    path = build("six-rod")                  # .../tenslab/firmware/native-<hash>/tenslab-fw
    path = build("six-rod", sanitize=True)   # the same under ASan+UBSan (tenslab-fw-asan)
    path = build("six-rod", target="avr")    # .../avr-<hash>/tenslab-avr-harness, beside tenslab-fw.elf
                                             # (the ATmega2560 image, avr-gcc) and tenslab-fw.hex

The firmware's sources are ``firmware/`` next to the ``tenslab`` package (a clone of the
repository); gcc and make are needed. Each robot header (tenslab.firmware.config) gets its
own folder under the cache (``$XDG_CACHE_HOME/tenslab/firmware``, else
``~/.cache/tenslab/firmware``), named by target and a hash of the header and the clone's
path; make rebuilds there when a source changed. An fcntl lock per folder lets concurrent processes (pytest-xdist
workers) build the same robot without racing: the second waits and finds it built.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from ..errors import TenslabError
from .config import header

TARGETS = ("native", "avr")
BINARY = {False: "tenslab-fw", True: "tenslab-fw-asan"}
AVR_HARNESS, AVR_ELF = "tenslab-avr-harness", "tenslab-fw.elf"
AVR_MAX_CHANNELS = 24  # the ATmega2560 carrier (firmware/src/avr/board.h): 24 EN pins, 24 pot inputs
# what the avr target needs beyond make and gcc: the program on PATH, or the file, and its package
_AVR_TOOLS = (("avr-gcc", "gcc-avr"), ("avr-objcopy", "binutils-avr"), ("avr-size", "binutils-avr"))
_AVR_FILES = (("/usr/lib/avr/include/avr/io.h", "avr-libc"), ("/usr/include/simavr/sim_avr.h", "libsimavr-dev"))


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


def avr_missing() -> str | None:
    """What the avr target lacks on this machine (a sentence naming the Debian packages), or None."""
    missing = sorted({pkg for tool, pkg in _AVR_TOOLS if shutil.which(tool) is None}
                     | {pkg for path, pkg in _AVR_FILES if not os.path.isfile(path)})
    if shutil.which("avr-gcc") and "avr-libc" in missing:  # avr-libc elsewhere: ask the compiler
        probe = subprocess.run(["avr-gcc", "-mmcu=atmega2560", "-E", "-x", "c", "-", "-o", os.devnull],
                               input="#include <avr/io.h>\n", capture_output=True, text=True)
        if probe.returncode == 0:
            missing.remove("avr-libc")
    if not missing:
        return None
    return ("the avr target needs " + ", ".join(missing) + " (apt-get install gcc-avr avr-libc binutils-avr "
            "simavr libsimavr-dev libsimavrparts1 pkg-config)")


def build(robot, *, target: str = "native", sanitize: bool = False, cache_dir: str | Path | None = None,
          **header_options) -> Path:
    """The firmware binary for `robot` (a Robot or name), built if needed; header_options go to
    tenslab.firmware.config.header (speed, seed, watchdog_ms, watchdog_action, ...)."""
    if target not in TARGETS:
        raise TenslabError(f"firmware target {target!r}: known targets are {', '.join(TARGETS)}")
    text = header(robot, **header_options)
    source = firmware_dir()
    _tools()
    if target == "avr":
        if sanitize:
            raise TenslabError("firmware target avr: no sanitizer build (the image runs in simavr)")
        missing = avr_missing()
        if missing:
            raise TenslabError(missing)
        n = int(re.search(r"#define FW_NCH (\d+)", text).group(1))
        if n > AVR_MAX_CHANNELS:
            name = getattr(robot, "name", robot)
            raise TenslabError(f"firmware target avr: robot {name} has {n} channels; the ATmega2560 board "
                               f"(firmware/src/avr/board.h) drives at most {AVR_MAX_CHANNELS}")
    # the header and the clone: two clones (worktrees) never share a folder, where make would
    # take one clone's older sources for up to date against the other's binary
    digest = hashlib.sha256(f"{source}\n{text}".encode()).hexdigest()[:16]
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
        goals = ["avr", "simavr-harness"] if target == "avr" else [goal]
        goal = " ".join(goals)
        proc = subprocess.run(["make", "-C", str(source), *goals, f"ROBOT_HEADER={robot_h}", f"BUILD={folder}"],
                              capture_output=True, text=True)
        if proc.returncode:
            lines = (proc.stderr or proc.stdout).strip().splitlines() or ["(no output)"]
            raise TenslabError(f"firmware build failed (make {goal} in {source}, exit {proc.returncode}): {lines[-1]}")
    binary = folder / (AVR_HARNESS if target == "avr" else BINARY[sanitize])
    if not binary.is_file() or (target == "avr" and not (folder / AVR_ELF).is_file()):
        raise TenslabError(f"firmware build left no {binary}")
    return binary


def main(argv=None) -> int:
    """python -m tenslab.firmware.build ROBOT [--asan | --avr]: build and print the binary's path
    (--avr: the simavr harness; the ELF and HEX are beside it)."""
    args = list(sys.argv[1:] if argv is None else argv)
    sanitize, avr = "--asan" in args, "--avr" in args
    args = [a for a in args if a not in ("--asan", "--avr")]
    if len(args) != 1:
        print("usage: python -m tenslab.firmware.build ROBOT [--asan | --avr]", file=sys.stderr)
        return 2
    try:
        print(build(args[0], sanitize=sanitize, target="avr" if avr else "native"))
    except TenslabError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
