"""`tenslab estop`: a person's stop, which must reach the robot they mean, fast.

Kept apart from the other hardware commands so that it imports only click, cli/ranges,
tenslab.drivers.ports (the URL check) and tenslab.portowner / tenslab.simstate (no numpy, no
pyserial) before the stop is asked for:
its start-up is most of a person's stop time (docs/drivers.md "Stopping the robot").
"""

from __future__ import annotations

import os
import time

import click

from ..errors import TenslabError
from .ranges import in_range  # (the range table alone: light)

PORT_HELP = "The robot's port: a device (/dev/ttyACM0), socket://127.0.0.1:7777 or sim://six-rod."
_SIM_CONFIRM_S = 2.0  # how long to wait for a frozen-looking sim process to take a stop from its inbox


def _port(ctx, param, value):
    from ..drivers.ports import check_url  # (no pyserial, no numpy: light)
    check_url(value)
    return value


def port_option(f):
    f = click.option("--retries", type=int, default=3, show_default=True, callback=in_range,
                     help="Extra attempts of a command whose reply did not come (the handshake's reads "
                          "always get at least 24).")(f)
    f = click.option("--timeout", type=float, default=0.25, show_default=True, callback=in_range,
                     help="Seconds to wait for each reply before trying again.")(f)
    return click.option("--port", "url", required=True, metavar="URL", help=PORT_HELP, callback=_port)(f)


class NotStopped(TenslabError):
    """The stop did not reach the robot (or it could not be confirmed); `advice`: what to do now."""

    def __init__(self, text: str, advice: str | None = None):
        super().__init__(text)
        self.advice = advice


@click.command()
@port_option
@click.option("--clear", is_flag=True, help="Clear the emergency stop (and every other latch) instead: "
                                            "a person's decision; refused while another process holds the port.")
def estop(url, timeout, retries, clear):
    """Emergency stop: every actuator stops and motion is refused until cleared.

    It reaches the robot whatever holds the port: if another process has it open (a
    `tenslab run`, `move`, `calibrate`; a sim:// robot lives inside that process), the stop
    goes through that process, which sends it to the firmware at once; if that process does
    not answer within 0.5 s (frozen, stopped), this command goes to the robot itself where the
    transport allows; if nobody holds the port, it opens the port itself. It says "latched"
    only when the robot's state read back is ESTOP; otherwise NOT stopped, in red, and exit 1.

    \b
    Examples:
      tenslab estop --port /dev/ttyACM0
      tenslab estop --port sim://six-rod        # any simulated six-rod a process holds
      tenslab estop --port /dev/ttyACM0 --clear
    """
    from .. import portowner as owner

    found = owner.holders(url)
    if clear:
        if found:
            raise TenslabError(f"port {url} is held by process {found[0].get('pid', '?')} "
                               f"({found[0].get('command', '?')}): clear the stop once it has ended")
        _clear(url, timeout, retries)
        return
    try:
        if len(found) > 1:
            raise _several(found, url)
        said = _through(found[0], url, timeout, retries) if found else _directly(url, timeout, retries)
    except (TenslabError, OSError) as exc:
        advice = getattr(exc, "advice", None) or (f"Press the robot's hardware stop or cut its power now; "
                                                  f"then check the port (tenslab probe --port {url})")
        click.secho(f"NOT stopped: {exc}. {advice}.", fg="red", bold=True, err=True)
        raise SystemExit(1) from None
    click.echo(f"emergency stop latched; {said} (tenslab estop --port {url} --clear to go on)")
    others = _other_sims(url) if not found else []
    if others:  # the person may have meant one of these: say so, and let a script notice
        click.secho("NOT stopped: " + "; ".join(
            f"process {h.get('pid', '?')} holds another simulated robot of that kind, {h.get('key')} "
            f"({h.get('command', '?')}): tenslab estop --port {h.get('key')} stops it" for h in others) + ".",
            fg="red", bold=True, err=True)
        raise SystemExit(1)


def _several(found: list[dict], url: str) -> NotStopped:
    """Which robot is meant is not clear: stop none, name them all."""
    listed = "; ".join(f"process {h.get('pid', '?')} holds {h.get('key', h.get('url'))} ({h.get('command', '?')})"
                       for h in found)
    return NotStopped(f"{len(found)} processes hold a robot that {url} names: {listed}; name the one you mean "
                      f"(e.g. --port {found[0].get('key', url)})",
                      advice="nothing was sent; run the command again with the robot's full URL")


def _other_sims(url: str) -> list[dict]:
    """The processes holding a simulated robot of the same kind as a sim:// URL names (any seed, any name)."""
    if not url.lower().startswith("sim://"):
        return []
    from .. import portowner as owner
    from ..simstate import identity
    return owner.holders(identity(url).exact.url.split("?")[0])


def _through(holder: dict, url: str, timeout: float, retries: int) -> str:
    """The stop through the process that holds the port; when it does not answer in time or
    cannot stop the robot, to the robot itself (what the transport allows)."""
    from .. import portowner as owner
    who = f"process {holder.get('pid', '?')} ({holder.get('command', '?')}), which holds the port,"
    try:
        if "socket" not in holder:
            raise OSError("it has no control socket")
        answer = owner.request_owner(holder, "ESTOP", timeout=owner.ANSWER_WAIT_S)
    except owner.OwnerSilent:
        why = f"{who} did not answer within {owner.ANSWER_WAIT_S:g} s (stopped or frozen?)"
    except OSError as exc:
        why = f"{who} could not be asked ({exc})"
    else:
        if answer.get("ok") and answer.get("state") == "ESTOP":
            return (f"state ESTOP (sent by process {answer.get('pid')}, which holds the port: "
                    f"{holder.get('command', '?')})")
        why = (f"{who} could not stop the robot: {answer.get('error')}" if not answer.get("ok") else
               f"{who} sent it, but the state it read back is {answer.get('state', '?')}, not ESTOP")
    try:
        done = _around(holder, url, timeout, retries, why)
    except NotStopped:
        raise
    except (TenslabError, OSError) as exc:
        raise NotStopped(f"{why}; going to the robot itself failed too: {exc}") from None
    return f"{done}; {why}"


def _around(holder: dict, url: str, timeout: float, retries: int, why: str) -> str:
    """ESTOP to the robot past its owner: a second connection (a served robot takes ESTOP from
    an observer; a pty or device nobody is reading), or a sim:// robot's stored state."""
    key = holder.get("key") or url
    if key.lower().startswith("sim://"):
        return _sim_inbox(holder, key, why)
    state = _link_estop(url, timeout, retries, own=False)
    if state != "ESTOP":
        raise NotStopped(f"{why}; sent ESTOP to the robot over a second connection, but it reads back {state}")
    return "state ESTOP, sent to the robot itself over a second connection (the owner will also stop it if it runs again)"


def _sim_inbox(holder: dict, key: str, why: str) -> str:
    """A sim:// robot lives in its holder's process: leave the stop in its stored state and wait
    for the process to take it (it looks every time its firmware runs)."""
    from .. import simstate
    ident = simstate.identity(key).exact
    before = simstate.load(simstate.state_path(ident)) or {}
    simstate.leave_stop(ident)
    inbox = simstate.inbox_path(ident)
    deadline = time.monotonic() + _SIM_CONFIRM_S
    while time.monotonic() < deadline:
        state = simstate.load(simstate.state_path(ident)) or {}
        if not os.path.exists(inbox) and "ESTOP" in state.get("latches", []) \
                and state.get("estops", 0) > before.get("estops", 0):
            return f"state ESTOP (its process took the stop from the robot's stored state {ident.url})"
        time.sleep(0.02)
    raise NotStopped(f"{why}; the stop waits in the simulated robot's stored state ({inbox}): its process "
                     f"latches it as of now when it runs again (its robot does not move while the process is frozen)",
                     advice=f"to be sure, end process {holder.get('pid', '?')} (kill {holder.get('pid', '?')})")


def _directly(url: str, timeout: float, retries: int) -> str:
    from .. import portowner as owner
    if url.lower().startswith("sim://"):
        try:
            return _sim_stored(url)
        except owner.PortInUse:  # a process opened it meanwhile: through that one
            found = owner.holders(url)
            if len(found) != 1:
                raise
            return _through(found[0], url, timeout, retries)
    state = _link_estop(url, timeout, retries, own=True)
    if state != "ESTOP":
        raise NotStopped(f"sent ESTOP, but the robot's state reads back {state}, not ESTOP")
    return "state ESTOP"


def _sim_stored(url: str) -> str:
    """No process runs the simulated robot: it is its stored state, stopped there (locked, so no
    process opens it meanwhile)."""
    from .. import portowner as owner
    from .. import simstate
    ident = _stored_robot(url, "nothing was sent; none of them is running")
    with owner.locked(ident.url):
        state = simstate.stop_stored(ident)
    if "ESTOP" not in state.get("latches", []):
        raise NotStopped(f"the stored state of {ident.url} reads back {state.get('latches')}, not ESTOP")
    return (f"state ESTOP, in the stored state of simulated robot {ident.url} (no process runs it: whichever "
            f"opens it next finds the stop latched; estops {state.get('estops')})")


def _stored_robot(url: str, advice: str):
    """The simulated robot a sim:// URL names when no process runs it: a URL without seed or
    name, the one robot with a stored state it covers (NotStopped naming several)."""
    from .. import simstate
    wanted = simstate.identity(url)
    known = simstate.stored(wanted) if None in (wanted.seed, wanted.name) else []
    if len(known) > 1:
        raise NotStopped(f"no process holds a robot {url} names and {len(known)} simulated robots it names have a "
                         f"stored state: {', '.join(k.url for k in known)}; name the one you mean", advice=advice)
    return known[0] if known else wanted.exact


def _link_estop(url: str, timeout: float, retries: int, own: bool) -> str:
    """ESTOP over a link of this process and the state STAT reads back (the link alone: no numpy)."""
    from ..drivers.link import Link
    with Link.open(url, timeout=timeout, retries=retries, heartbeat=False, own=own) as link:
        link.request("ESTOP")
        return link.request("STAT").fields.get("st", "?")


def _clear(url, timeout, retries) -> None:
    from ..drivers import Link
    from ..drivers.robot import read_status
    if url.lower().startswith("sim://"):  # the robot `estop --port sim://six-rod` stopped
        from ..simstate import identity
        try:
            robot = _stored_robot(url, "nothing was cleared")
        except NotStopped as exc:
            raise TenslabError(str(exc)) from None
        url = url if robot == identity(url).exact else robot.url  # the person's URL when it is that robot
    with Link.open(url, timeout=timeout, retries=retries, heartbeat=False, own=True) as link:
        link.request("CLEAR")
        status = read_status(link, int(link.hello.get("ch", 0)))
    click.echo(f"cleared; state {status.state}")
