"""`tenslab ports`, `probe`, `move`, `estop`: talking to a robot (or the simulated one) over a port.

A port is anything pyserial opens: a device (/dev/ttyACM0, COM3), socket://127.0.0.1:7777
(`tenslab sim serve`), or sim://six-rod?seed=1 (a simulated robot inside this command).
"""

from __future__ import annotations

import math

import click

from ..errors import TenslabError
from . import common

PORT_HELP = "The robot's port: a device (/dev/ttyACM0), socket://127.0.0.1:7777 or sim://six-rod."


def _positive_seconds(ctx, param, value):
    if value is not None and not (0 < value < math.inf):
        raise TenslabError(f"--timeout {value:g}: give a number of seconds > 0 (e.g. 0.25)")
    return value


def _retries(ctx, param, value):
    if value is not None and not 0 <= value <= 100:
        raise TenslabError(f"--retries {value}: give 0..100 extra attempts")
    return value


def _port(ctx, param, value):
    from ..portowner import check_url  # (not through tenslab.drivers: estop must start fast)
    check_url(value)
    return value


def port_option(f):
    f = click.option("--retries", type=int, default=3, show_default=True, callback=_retries,
                     help="Extra attempts of a command whose reply did not come (the handshake's reads "
                          "always get at least 24).")(f)
    f = click.option("--timeout", type=float, default=0.25, show_default=True, callback=_positive_seconds,
                     help="Seconds to wait for each reply before trying again.")(f)
    return click.option("--port", "url", required=True, metavar="URL", help=PORT_HELP, callback=_port)(f)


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
@click.option("--ramp-speed", type=float, default=1.0, show_default=True, metavar="CM/S",
              help="Speed of the edge that moves most; the others keep in step.")
@click.option("--no-wait", is_flag=True, help="Return once the ramp is sent, without waiting to settle.")
@click.option("--calibration", "calibration_path", type=click.Path(exists=True, dir_okay=False), metavar="FILE",
              help="In-robot calibration (tenslab calibrate): lengths are then true actuator lengths, "
                   "through the fitted conversions.")
@click.argument("lengths", nargs=-1, required=True, metavar="EDGE=CM...")
@common.json_option
def move(url, timeout, retries, robot_name, numbering, ramp_speed, no_wait, calibration_path, lengths, as_json):
    """Move edges to lengths in cm (the others stay), e.g. tenslab move --port URL 1-5=25 2-7=22.

    Lengths are checked against each edge's range before anything is sent. Without --robot
    the robot is the one the firmware names.
    """
    from ..drivers import connect

    calibrations = None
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
        items = [part for item in lengths for part in item.replace(",", " ").split()]
        targets = common.parse_assignments_cm(driver.robot, items, numbering, what="move")
        start = driver.present_actuation()
        d = start.copy()
        for e, metres in targets.items():
            d[e] = metres
        distance = float(max(abs(d - start)))
        say(f"moving {len(targets)} edge(s) up to {distance * 100:.2f} cm at {ramp_speed:g} cm/s "
            f"(about {distance * 100 / ramp_speed / driver.link.timescale:.1f} s); "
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


def _number(x: float):
    return None if x != x else float(x)  # NaN (no sensor) -> null


@click.command()
@port_option
@click.option("--clear", is_flag=True, help="Clear the emergency stop (and every other latch) instead: "
                                            "a person's decision; refused while another process holds the port.")
def estop(url, timeout, retries, clear):
    """Emergency stop: every actuator stops and motion is refused until cleared.

    It reaches the robot whatever holds the port: if another process has it open (a
    `tenslab run`, `move`, `calibrate`; a sim:// robot lives inside that process), the stop
    goes through that process, which sends it to the firmware at once; otherwise this
    command opens the port itself. If the robot cannot be reached it says NOT stopped, in
    red, and exits 1: then use the robot's hardware stop or cut its power.

    \b
    Examples:
      tenslab estop --port /dev/ttyACM0
      tenslab estop --port /dev/ttyACM0 --clear
    """
    from .. import portowner as owner

    holder = owner.find_owner(url)
    if clear:
        if holder is not None:
            raise TenslabError(f"port {url} is held by process {holder.get('pid', '?')} "
                               f"({holder.get('command', '?')}): clear the stop once it has ended")
        _clear(url, timeout, retries)
        return
    try:
        if holder is not None:
            answer = _estop_through(holder)
            _latched_or_exit(answer.get("state", "?"), url)
            click.echo(f"emergency stop latched; state {answer.get('state', '?')} (sent by process "
                       f"{answer.get('pid')}, which holds the port: {holder.get('command', '?')}; "
                       f"tenslab estop --port {url} --clear to go on)")
            return
        state = _estop_directly(url, timeout, retries)
    except (TenslabError, OSError) as exc:
        _not_stopped(f"NOT stopped: {exc}", url)
    _latched_or_exit(state, url)
    note = ("; a sim:// robot lives inside the process that opened it and none has it open, so this "
            "stopped a new one in this command" if url.lower().startswith("sim://") else "")
    click.echo(f"emergency stop latched; state {state} (tenslab estop --port {url} --clear to go on){note}")


def _latched_or_exit(state: str, url: str) -> None:
    """"latched" is said only when the STAT read back after the stop shows ESTOP latched (st is
    ESTOP whenever it is, docs/protocol.md): a reply alone proves nothing once it was cleared."""
    if state != "ESTOP":
        _not_stopped(f"NOT confirmed: the robot answered the stop but its status reads {state}, not ESTOP", url)


def _not_stopped(text: str, url: str):
    click.secho(f"{text}. Press the robot's hardware stop or cut its power now; "
                f"then check the port (tenslab probe --port {url}).", fg="red", bold=True, err=True)
    raise SystemExit(1)


def _estop_through(holder: dict) -> dict:
    """ESTOP through the process that holds the port; TenslabError when it did not happen."""
    from .. import portowner as owner
    if "socket" not in holder:
        raise TenslabError(f"process {holder.get('pid', '?')} holds the port but has no control socket yet")
    try:
        answer = owner.request_owner(holder, "ESTOP")
    except OSError as exc:
        raise TenslabError(f"process {holder.get('pid', '?')} holds the port and did not answer ({exc})") from None
    if not answer.get("ok"):
        raise TenslabError(f"process {answer.get('pid', '?')} holds the port and could not stop the robot: "
                           f"{answer.get('error')}")
    return answer


def _estop_directly(url, timeout, retries) -> str:
    from ..drivers import Link
    from ..drivers.robot import read_status
    with Link.open(url, timeout=timeout, retries=retries, heartbeat=False, own=True) as link:
        link.request("ESTOP")
        return read_status(link, int(link.hello.get("ch", 0))).state


def _clear(url, timeout, retries) -> None:
    from ..drivers import Link
    from ..drivers.robot import read_status
    with Link.open(url, timeout=timeout, retries=retries, heartbeat=False, own=True) as link:
        link.request("CLEAR")
        status = read_status(link, int(link.hello.get("ch", 0)))
    click.echo(f"cleared; state {status.state}")
