"""`tenslab firmware serve` (the reference firmware behind a pty, on tenslab's plant) and
`tenslab firmware check` (the conformance suite, against any firmware on any port) and `tenslab
firmware sketch` (the ATmega2560 firmware as an Arduino-IDE sketch)."""

from __future__ import annotations

import time

import click

from . import common


@click.group()
def firmware():
    """The reference firmware: serve it on the simulated robot, check any firmware's conformance."""


@firmware.command()
@click.option("--target", type=click.Choice(["native", "avr"]), default="native", show_default=True,
              help="native: the firmware as a Linux process behind a pty; avr: the ATmega2560 image in simavr (issue 20).")
@common.robot_option(required=False)
@click.option("--physics", type=click.Choice(["relax", "mujoco"]), default="relax", show_default=True,
              help="The plant: relax (tenslab's solver, free-floating) or mujoco (standing on the floor, rolling).")
@click.option("--seed", type=int, default=0, show_default=True, help="Hidden springs, actuator calibration, noise.")
@click.option("--speed", type=float, default=0.02, show_default=True, metavar="M/S", help="Actuator speed.")
@click.option("--base", default="", metavar="LABELS",
              help="With --physics mujoco: the polygon the robot is set down on, node labels (e.g. 2,7,9; "
                   "default: its first polygon). A run's first policy needs the robot on its base: forward-roll "
                   "starts on 2,7,9.")
@click.option("--watchdog", type=float, default=1.0, show_default=True, metavar="S",
              help="The firmware's watchdog: silence after which it holds (HELLO wd=).")
def serve(target, robot_name, physics, seed, speed, base, watchdog):
    """Run the reference firmware on the simulated robot until Ctrl-C; first line: `port: /dev/pts/N`.

    Builds the firmware for the robot if needed (gcc, make), serves the robot's plant to it
    over the plant link and relays the firmware's messages on stderr.

    \b
    Example:
      tenslab firmware serve --robot six-rod     # then: tenslab firmware check --port /dev/pts/N
      tenslab firmware serve --physics mujoco --base 2,7,9 --seed 1 --speed 0.1
                                                 # then: tenslab run forward-roll --port /dev/pts/N
    """
    import signal

    from ..firmware.serve import Served, wait_until_exit
    from ..sim import SimConfig

    if base and physics != "mujoco":
        raise click.UsageError("--base: only with --physics mujoco (the relax twin floats: it stands on nothing)")
    robot = common.load_robot_arg(robot_name or "six-rod")
    config = SimConfig(seed=seed, speed=speed, physics=physics, base=base, watchdog=watchdog)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C is heard even where SIGINT came ignored
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    served = Served(robot, config, target=target, log=lambda line: click.echo(line, err=True))
    try:
        served.start()
        click.echo(f"port: {served.port}")  # (click.echo flushes: a script waits for this line)
        click.echo(f"{target} firmware of {robot.name} (seed {seed}, {physics} plant {served.plant.path}); "
                   f"state {served.state_path}; Ctrl-C ends it", err=True)
        code = wait_until_exit(served)
        raise SystemExit(f"the firmware exited on its own (exit {code})")
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not leave the firmware running
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        served.stop()


@firmware.command()
@click.option("--port", "url", required=True, metavar="URL",
              help="The firmware's port: a device (/dev/ttyACM0), /dev/pts/N, socket://127.0.0.1:7777 or sim://six-rod.")
@common.json_option
def check(url, as_json):
    """Run the conformance suite (each clause of docs/protocol.md) against a firmware; exit 1 on any failure.

    It makes only small moves within range, holds at the end, and clears only the latches it
    raised itself. Progress on stderr.

    \b
    Example:
      tenslab firmware check --port /dev/ttyACM0
    """
    import dataclasses

    from ..firmware.check import check_port, print_progress, summary

    start = time.monotonic()
    results = check_port(url, progress=print_progress)
    seconds = time.monotonic() - start
    click.echo(summary(results, seconds), err=True)
    if as_json:
        common.emit_json([{k: v for k, v in dataclasses.asdict(r).items() if k != "seconds"} for r in results])
    failed = any(r.ok is False for r in results)
    not_run = any(r.ok is None for r in results)
    raise SystemExit(1 if failed else 2 if not_run else 0)


@firmware.command()
@common.robot_option(required=False)
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=".", show_default=True,
              help="Where the sketch folder tenslab_fw/ is written.")
@click.option("--watchdog", type=float, default=1.0, show_default=True, metavar="S",
              help="The firmware's watchdog: silence after which it holds (HELLO wd=).")
@click.option("--watchdog-action", type=click.Choice(["hold", "release"]), default="hold", show_default=True,
              help="What the watchdog does to the motors (release: spools pay out).")
def sketch(robot_name, out_dir, watchdog, watchdog_action):
    """Write the ATmega2560 firmware for a robot as an Arduino-IDE sketch (Arduino Mega 2560).

    Open tenslab_fw/tenslab_fw.ino in the Arduino IDE, pick the board "Arduino Mega or Mega
    2560" and Upload; or flash the HEX of `python -m tenslab.firmware.build ROBOT --avr` with
    avrdude (docs/firmware.md, "The ATmega2560 build").

    \b
    Example:
      tenslab firmware sketch --robot six-rod --out ~/Arduino
    """
    from ..firmware.sketch import write_sketch

    robot = common.load_robot_arg(robot_name or "six-rod")
    folder = write_sketch(robot, out_dir, watchdog_ms=round(watchdog * 1000), watchdog_action=watchdog_action)
    click.echo(str(folder / "tenslab_fw.ino"))
