"""The ATmega2560 firmware as an Arduino-IDE sketch: one folder a lab opens and uploads.

    write_sketch(robot, "out")          # out/tenslab_fw/: tenslab_fw.ino + the C sources + robot.h

The Arduino IDE compiles every .c file beside a sketch's .ino and links them with its core
library. The firmware brings its own main() (firmware/src/avr/hal_avr.c) and interrupt
handlers, and uses nothing of the core, so the linker takes none of the core's objects (its
main(), millis() and Serial are never referenced): the image is the one `make avr` builds,
compiled with the IDE's own flags. The folder is flat: the IDE copies a sketch folder
elsewhere to build it, so nothing in it may point outside.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import TenslabError
from .build import AVR_MAX_CHANNELS, firmware_dir
from .config import header

NAME = "tenslab_fw"  # the IDE wants the folder and the .ino named alike
SOURCES = ("src/fw.c", "src/frame.c", "src/avr/hal_avr.c")
HEADERS = ("src/fw.h", "src/frame.h", "src/hal.h", "src/avr/board.h")

INO = """\
/* tenslab reference firmware for the Arduino Mega 2560 (ATmega2560), robot {robot}.
 *
 * Written by `tenslab firmware sketch --robot {robot}`; the C files beside this one are the
 * firmware (docs/firmware.md, "The ATmega2560 build"), robot.h is the robot's channel table.
 * Tools > Board: "Arduino Mega or Mega 2560", Processor: "ATmega2560", then Upload.
 *
 * This file is empty on purpose: the firmware has its own main() and interrupt handlers in
 * hal_avr.c and uses nothing of the Arduino core (no setup(), loop(), Serial or millis()), so
 * the IDE links none of it. The host port runs at 115200 baud, 8N1. Pin map: board.h.
 */
"""


def write_sketch(robot, out_dir: str | Path, **header_options) -> Path:
    """Write the sketch folder for `robot` (a Robot or name) into out_dir; its path.
    header_options go to tenslab.firmware.config.header (watchdog_ms, watchdog_action, serial, ...)."""
    text = header(robot, **header_options)
    name = getattr(robot, "name", robot)
    n = int(next(line.split()[2] for line in text.splitlines() if line.startswith("#define FW_NCH ")))
    if n > AVR_MAX_CHANNELS:
        raise TenslabError(f"firmware sketch: robot {name} has {n} channels; the ATmega2560 board "
                           f"(firmware/src/avr/board.h) drives at most {AVR_MAX_CHANNELS}")
    folder = Path(out_dir) / NAME
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TenslabError(f"firmware sketch: cannot create {folder} ({exc.strerror})") from None
    source = firmware_dir()
    for rel in SOURCES + HEADERS:
        (folder / Path(rel).name).write_text((source / rel).read_text())
    (folder / "robot.h").write_text(text)
    (folder / f"{NAME}.ino").write_text(INO.format(robot=name))
    return folder
