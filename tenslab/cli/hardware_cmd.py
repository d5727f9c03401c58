"""`tenslab ports`, `probe`, `move`, `estop`: talking to a robot (or the simulated one) over a port.

A port is anything pyserial opens: a device (/dev/ttyACM0, COM3), socket://127.0.0.1:7777
(`tenslab sim serve`), or sim://six-rod?seed=1 (a simulated robot inside this command).
"""

from __future__ import annotations

import click

from ..errors import TenslabError
from . import common
from .estop_cmd import PORT_HELP, estop, port_option  # noqa: F401 (estop: where it was; its own module starts fast)


@click.command()
@common.json_option
def ports(as_json):
    """List this machine's serial ports."""
    from ..drivers import list_ports

    found = list_ports()
    if as_json:
        common.emit_json({"ports": found})
        return
    for p in found:
        click.echo(f"{p['device']:<20} {p['description']:<40} {p['hwid']}")
    if not found:
        click.echo("no serial ports found")
    click.echo("also: sim://six-rod?seed=1 (a simulated robot in-process), "
               "socket://127.0.0.1:7777 (tenslab sim serve --port 7777)")


@click.command()
@port_option
@common.json_option
def probe(url, timeout, retries, as_json):
    """Handshake with the firmware and show its channels and status (changes nothing).

    \b
    Example:
      tenslab probe --port sim://six-rod
    """
    from ..drivers import Link
    from ..drivers.edges import edge_for
    from ..drivers.robot import read_handshake, read_status

    with Link.open(url, timeout=timeout, retries=retries, heartbeat=False, own=True) as link:
        hs = read_handshake(link)
        status = read_status(link, hs.n_channels)
        # a probe only reads: its POS (a long reply, the likeliest to arrive damaged) gets the
        # handshake's retries, so probe connects wherever a session's handshake does
        units = [int(v) for v in link.request("POS", retries=link.handshake_retries).values]
    positions = [edge_for(ch).to_metres(u) for ch, u in zip(hs.channels, units)]  # nominal calibration
    if as_json:
        common.emit_json({"port": url, "handshake": hs.as_dict(), "positions_m": positions,
                          "status": {"state": status.state, "latches": list(status.latches),
                                     "moving": status.moving.tolist(), "faults": status.faults.tolist(),
                                     "boot": status.boot, "bad_frames": status.bad_frames}})
        return
    click.echo(f"port      {url}")
    click.echo(f"robot     {hs.robot} ({hs.n_channels} channels), protocol {hs.protocol}")
    click.echo(f"firmware  {hs.firmware}, serial {hs.serial}, boot {hs.boot}")
    click.echo(f"watchdog  {hs.watchdog_s * 1000:.0f} ms ({hs.watchdog_action})")
    click.echo(f"status    {status.state}; latched: {', '.join(status.latches) or 'none'}; "
               f"moving: {_channels(status.moving)}; stalled: {_channels(status.faults)}; "
               f"bad frames: {status.bad_frames}")
    click.echo(f"{'ch':>3} {'edge':>6} {'kind':>5} {'min':>8} {'max':>8} {'unit':>4} {'speed/s':>8} "
               f"{'position':>8} {'cm':>7}  length sensor")
    for ch, u, m in zip(hs.channels, units, positions):
        click.echo(f"{ch.index:>3} {ch.edge or '-':>6} {ch.kind:>5} {ch.lo:>8} {ch.hi:>8} {ch.unit:>4} "
                   f"{ch.speed:>8} {u:>8} {m * 100:>7.2f}  {'yes' if ch.length_sensor else 'no'}")


def _channels(mask) -> str:
    picked = [str(i) for i, flag in enumerate(mask) if flag]
    return ",".join(picked) if picked else "none"


@click.command()
@port_option
@common.robot_option(required=False)
@common.numbering_option
@click.option("--ramp-speed", type=float, default=1.0, show_default=True, metavar="CM/S", callback=common.in_range,
              help="Speed of the edge that moves most; the others keep in step.")
@click.option("--no-wait", is_flag=True, help="Return once the ramp is sent, without waiting to settle.")
@click.option("--calibration", "calibration_path", type=click.Path(exists=True, dir_okay=False), metavar="FILE",
              help="In-robot calibration (tenslab calibrate): lengths are then true actuator lengths, "
                   "through the fitted conversions.")
@common.calibration_serial_option
@click.argument("lengths", nargs=-1, required=True, metavar="EDGE=CM...")
@common.json_option
def move(url, timeout, retries, robot_name, numbering, ramp_speed, no_wait, calibration_path, calibration_serial,
         lengths, as_json):
    """Move edges to lengths in cm (the others stay), e.g. tenslab move --port URL 1-5=25 2-7=22.

    Lengths are checked against each edge's range before anything is sent. Without --robot
    the robot is the one the firmware names.
    """
    from ..drivers import connect

    calibrations, cal = None, None
    if calibration_path:
        from ..calibration.files import load_calibration
        from ..model import Model
        cal = load_calibration(calibration_path)
        robot_name = robot_name or cal.robot
        calibrations = Model.load(common.load_robot_arg(robot_name), calibration=cal).driver_calibrations()
        if calibrations is None:
            raise TenslabError(f"{calibration_path}: has no actuator conversions (an in-robot calibration "
                               f"recorded by tenslab calibrate --port has them)")
    say = (lambda text: click.echo(text, err=True)) if not as_json else (lambda text: None)
    say(f"connecting to {url} ...")
    with connect(url, robot_name, calibrations, timeout=timeout, retries=retries) as driver:
        if cal is not None:
            common.check_calibration_serial(cal, driver.handshake.serial, calibration_serial)
        items = [part for item in lengths for part in item.replace(",", " ").split()]
        targets = common.parse_assignments_cm(driver.robot, items, numbering, what="move")
        start = driver.present_actuation()
        d = start.copy()
        for e, metres in targets.items():
            d[e] = metres
        _refuse_latched(driver, url)  # before "moving ...": a latched robot would refuse the first command
        distance = float(max(abs(d - start)))
        speed = min(ramp_speed / 100.0, *(e.speed_m_s for e in driver.edges))  # the driver's own cap
        say(f"moving {len(targets)} edge(s) up to {distance * 100:.2f} cm at {speed * 100:g} cm/s "
            f"(about {distance / speed / driver.link.timescale:.1f} s); "
            f"tenslab estop --port {url} stops it")
        driver.command(d, ramp_speed=ramp_speed / 100.0, wait=not no_wait)
        say("settled; measuring" if not no_wait else "ramp sent; measuring")
        m = driver.measure()
    names = {e: driver.robot.edge_name(e, numbering) for e in targets}
    if as_json:
        common.emit_json({"port": url, "edges": {names[e]: {
            "target_m": float(d[e]), "d_m": float(m.d[e]), "length_m": _number(m.edge_lengths[e]),
            "tension_N": _number(m.tensions[e])} for e in targets}, "state": m.status.state})
        return
    click.echo(f"{'edge':>6} {'target cm':>9} {'now cm':>7} {'length cm':>9}")
    for e in targets:
        length = "-" if m.edge_lengths[e] != m.edge_lengths[e] else f"{m.edge_lengths[e] * 100:.2f}"
        click.echo(f"{names[e]:>6} {d[e] * 100:>9.2f} {m.d[e] * 100:>7.2f} {length:>9}")
    click.echo(f"state: {m.status.state}")


def _refuse_latched(driver, url) -> None:
    """TenslabError when the robot holds a latch: nothing is sent, and only a person clears it."""
    status = driver.status()
    if status.latches:
        raise TenslabError(f"the robot on {url} is latched ({', '.join(status.latches)}, state {status.state}): "
                           f"nothing was moved; a person clears it with tenslab estop --port {url} --clear")


def _number(x: float):
    return None if x != x else float(x)  # NaN (no sensor) -> null
