"""`tenslab sim serve`: a simulated robot on loopback TCP or a pty, for the other commands to drive."""

from __future__ import annotations

import click

from . import common


@click.group()
def sim():
    """The simulated robot (the same firmware protocol as a real one)."""


@sim.command()
@common.robot_option()
@click.option("--port", "tcp_port", type=int, default=None, metavar="PORT", callback=common.in_range,
              help="Serve on 127.0.0.1:PORT (reach it as socket://127.0.0.1:PORT).")
@click.option("--pty", is_flag=True, help="Serve on a pseudo-terminal instead (for a serial terminal).")
@click.option("--seed", type=int, default=0, show_default=True, help="Hidden springs, noise and faults.")
@click.option("--speed", type=float, default=2.0, show_default=True, metavar="CM/S", help="Actuator speed.")
@click.option("--watchdog", type=float, default=1.0, show_default=True, metavar="S",
              help="Host silence before the watchdog trips.")
@click.option("--corrupt", type=float, default=0.0, metavar="P", help="Probability that a byte is corrupted.")
@click.option("--drop", type=float, default=0.0, metavar="P", help="Probability that a frame is lost.")
@click.option("--lenient", is_flag=True, help="Accept frames without checksum (typing by hand).")
@click.option("--physics", default="relax", show_default=True, metavar="relax|mujoco",
              help="The robot's physics: relax (tenslab's solver, free-floating) or mujoco (the MuJoCo plant, "
                   "standing on the floor under its weight, tipping and rolling as its actuators move; "
                   "--option base=2,7,9 sets it down on that polygon).")
@click.option("--option", "options", multiple=True, metavar="KEY=VALUE",
              help="Any sim option of a sim:// URL, SI units (e.g. noise=0.002, watchdog_action=release).")
def serve(robot_name, tcp_port, pty, seed, speed, watchdog, corrupt, drop, lenient, physics, options):
    """Run a simulated robot until Ctrl-C. Binds 127.0.0.1 only.

    \b
    Examples:
      tenslab sim serve --robot six-rod --port 7777     # then: tenslab probe --port socket://127.0.0.1:7777
      tenslab sim serve --robot twelve-rod --pty --lenient --watchdog 600   # typing by hand
    """
    from ..errors import TenslabError
    from ..sim import SimConfig, SimRobot
    from ..sim.server import PtyBridge, SimServer, last_boot, save_boot

    if (tcp_port is None) == (not pty):
        raise TenslabError("give one of --port PORT or --pty")
    settings = {"seed": seed, "speed": speed / 100.0, "watchdog": watchdog, "corrupt": corrupt, "drop": drop,
                "lenient": lenient, "physics": physics}
    for item in options:
        key, sep, value = item.partition("=")
        if not sep:
            raise TenslabError(f"--option {item!r} is not KEY=VALUE")
        settings[key] = value
    robot = common.load_robot_arg(robot_name)
    config = SimConfig.from_options(settings)
    serial_number = f"SIM-{robot.name}-{config.seed:04d}"
    if tcp_port is not None and not 0 <= tcp_port <= 65535:
        raise TenslabError(f"--port {tcp_port}: a TCP port is 1..65535 (0: any free one)")
    # the boot counter survives a restart, as a real firmware keeps it in non-volatile memory
    simulated = SimRobot(robot, config, boot=last_boot(serial_number))
    save_boot(serial_number, simulated.firmware.boot)
    server = PtyBridge(simulated) if pty else SimServer(simulated, tcp_port)
    where = server.path if pty else server.url
    firmware = simulated.firmware
    click.echo(f"simulated {robot.name} (serial {firmware.serial}) on {where}", err=True)
    click.echo(f"  tenslab probe --port {where}" if not pty else
               f"  python -m serial.tools.miniterm --echo --eol LF {where}   (type: $1 ESTOP; the watchdog trips "
               f"{watchdog:g} s after the last frame)", err=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
        save_boot(serial_number, simulated.firmware.boot)  # resets while serving count too
