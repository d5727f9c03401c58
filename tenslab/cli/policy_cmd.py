"""`tenslab policy show|check|predict|map|primitive|list`: inspect and move policy files."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from . import common

POLICY_ARG = click.argument("policy_file", metavar="POLICY")


def replay_options(f):
    """POLICY, --numbering, --tol, --max-iter, --json: what every replaying command takes."""
    for option in (common.json_option, common.accuracy_options, common.numbering_option, POLICY_ARG):
        f = option(f)
    return f
POLICY_HELP = ("POLICY is a policy .toml file or a shipped policy: table1-co, table1-oc, table1-oo, table1-pd, "
               "table1-dp, table2-mgmc-co, table4-mgmc-pd, table4-mgmc-dp, neutral-six-rod, "
               "neutral-twelve-rod-16cm, neutral-twelve-rod-12cm.")


@click.group()
def policy():
    """Show, check, predict, map by symmetry and chain policy files.

    Polygons and edges are printed in the policy file's numbering unless --numbering says
    otherwise; --json output is in SI units.
    """


def _replayed(policy_file, numbering, options):
    from ..policies.replay import replay
    pol = common.load_policy_arg(policy_file)
    if numbering is not None:
        pol.robot.label(0, numbering)  # unknown numbering -> a clear error now
    return replay(pol, options), numbering or pol.numbering


@policy.command()
@replay_options
@click.option("--edges", is_flag=True, help="Also print every edge's length and tension.")
def show(policy_file, numbering, options, as_json, edges):
    """Replay a policy: heuristic, predicted landing, actuated edges, energies.

    \b
    Example: tenslab policy show table2-mgmc-co
    """
    rep, num = _replayed(policy_file, numbering, options)
    if as_json:
        common.emit_json(common.replay_json(rep, num))
    else:
        common.echo_replay(rep, num, edges=edges)
    if not rep.result.converged:
        raise SystemExit(1)


@policy.command()
@replay_options
@click.option("--physics", type=click.Choice(["solver", "mujoco"]), default="solver", show_default=True,
              help="mujoco: also roll the step on the MuJoCo plant (as `policy roll`, friction 0.8, 5 s ramp) and "
                   "check that it comes to rest where the file says.")
def check(policy_file, numbering, options, as_json, physics):
    """Check a policy: it loads, its relaxation converges, its heuristic is <= 0, and it is
    predicted to land where the file says (with --physics mujoco: also on the plant). Exit
    status 1 if any of this fails."""
    rep, num = _replayed(policy_file, numbering, options)
    problems = rep.problems()
    plant = None
    if physics == "mujoco":
        plant, problem = _plant_check(rep.policy, num, rep.policy.base or rep.landing.polygons[0])
        problems += [problem] if problem else []
    if as_json:
        common.emit_json({**common.replay_json(rep, num), **({"plant": plant} if plant else {}), "ok": not problems})
    else:
        common.echo_replay(rep, num)
        if plant:
            click.echo(f"on the plant (friction {plant['friction']:g}, ramp {plant['ramp_s']:g} s): bases "
                       + " -> ".join(str(b) for b in plant["bases"])
                       + (f", at rest on {plant['rest_base']}" if plant["at_rest"] else ", not at rest")
                       + (f"; tips at {plant['tip_s']:.2f} s" if plant["tip_s"] is not None else "; does not tip"))
        click.echo("ok" if not problems else "problems:\n" + "\n".join(f"  - {p}" for p in problems))
    if problems:
        raise SystemExit(1)


def _plant_check(pol, num, base) -> tuple[dict, str | None]:
    """The policy rolled on the plant with `policy roll`'s defaults: (its summary with
    lands_as_file, a problem or None)."""
    from ..physics.rolling import RollSettings
    settings = RollSettings()
    robot = pol.robot
    result = settings.roll(pol, base)
    nodes = lambda p: common.nodes_json(robot, p, num)  # noqa: E731
    lands = None if pol.landing is None else result.lands_on(pol.landing)
    out = {**settings.record(), **result.summary(robot, nodes), "lands_as_file": lands,
           "expected_landing": None if pol.landing is None else nodes(pol.landing)}
    if lands is False:
        where = f"comes to rest on {out['rest_base']}" if result.at_rest else \
            f"is not at rest after {settings.settle_s:g} s (touching the floor: {out['final_contact']})"
        return out, (f"on the plant (friction {settings.friction:g}, ramp {settings.ramp_s:g} s) it {where}, "
                     f"the file says it lands on {out['expected_landing']}")
    return out, None


@policy.command()
@replay_options
def predict(policy_file, numbering, options, as_json):
    """Predict the step: quasi-static tipping from the base until the shape comes to rest."""
    rep, num = _replayed(policy_file, numbering, options)
    robot, landing = rep.policy.robot, rep.landing
    if as_json:
        common.emit_json(common.replay_json(rep, num))
        return
    click.echo(f"{rep.policy.name}: {landing.step_name(robot)} step; {landing.message}")
    for n, poly in enumerate(landing.polygons):
        how = "base" if n == 0 else f"rolled over {common.nodes_json(robot, landing.axes[n - 1], num)}"
        click.echo(f"  {robot.polygon_type(poly):>24} {str(common.nodes_json(robot, poly, num)):<16} "
                   f"GCoM {landing.margins[n] * 100:+6.2f} cm from the nearest side ({how})")


@policy.command("map")
@POLICY_ARG
@click.option("--base", required=True, metavar="NODES", help='New base polygon, e.g. "2 7 9" (same type as the policy\'s).')
@click.option("--axis", required=True, metavar="A B", help='New rotation axis, an edge of the new base, e.g. "2 9".')
@click.option("--output", "-o", type=click.Path(dir_okay=False, path_type=Path), help="Write the mapped policy file here.")
@common.numbering_option
@common.accuracy_options
@common.json_option
def map_cmd(policy_file, base, axis, output, numbering, options, as_json):
    """Map a policy by the robot's symmetry onto another base polygon and axis.

    --base and --axis are in --numbering (default: the policy file's). The mapped policy is
    replayed and reported; on a symmetric robot it scores the same heuristic.
    """
    from ..policies.files import write_policy
    from ..policies.replay import replay
    from ..policies.symmetry import map_policy

    pol = common.load_policy_arg(policy_file)
    num = numbering or pol.numbering
    new_base = common.parse_nodes(pol.robot, base, num, "--base")
    new_axis = common.parse_nodes(pol.robot, axis, num, "--axis", size=2)
    mapped = map_policy(pol, new_base, new_axis, name=output.stem if output else None)
    mapped = _in_numbering(mapped, num)
    rep = replay(mapped, options)
    if output:
        write_policy(mapped, output, num, comments=(f"{pol.name} mapped by symmetry onto base {base}, axis {axis} "
                                                    f"(tenslab policy map)",))
    if as_json:
        common.emit_json({**common.replay_json(rep, num), "output": str(output) if output else None})
    else:
        common.echo_replay(rep, num)
        if output:
            click.echo(f"wrote {output}")
    if not rep.result.converged:
        raise SystemExit(1)


def _in_numbering(policy, numbering):
    return dataclasses.replace(policy, numbering=numbering)


@policy.command()
@POLICY_ARG
@click.argument("kind", type=click.Choice(["forward", "left", "right"]))
@click.option("--then", "then_policy", metavar="POLICY",
              help="Second policy for the intermediate polygon when the first comes to rest there "
                   "(e.g. table1-oc after table2-mgmc-co).")
@click.option("--steps", type=click.IntRange(1, 50), default=3, show_default=True, help="Steps in the chain.")
@click.option("--output-dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write every mapped policy of the chain as a file into this folder.")
@common.numbering_option
@common.accuracy_options
@common.json_option
def primitive(policy_file, kind, then_policy, steps, output_dir, numbering, options, as_json):
    """Chain steps into a motion primitive: forward, turn left or turn right.

    \b
    Examples:
      tenslab policy primitive table2-mgmc-co forward --then table1-oc --steps 4
      tenslab policy primitive table4-mgmc-pd left --then table4-mgmc-dp
    """
    from ..policies.files import write_policy
    from ..policies.primitives import primitive as chain

    first = common.load_policy_arg(policy_file)
    policies = [first] + ([common.load_policy_arg(then_policy, first.robot)] if then_policy else [])
    num = numbering or first.numbering
    result = chain(policies, kind, steps, options)
    robot = first.robot
    rows = []
    for n, step in enumerate(result.steps, start=1):
        for k, (pol, rep) in enumerate(step.parts):
            path = None
            if output_dir:
                output_dir.mkdir(parents=True, exist_ok=True)
                path = output_dir / f"{n:02d}{'ab'[k]}-{pol.name}.toml"
                write_policy(_in_numbering(pol, num), path, num,
                             comments=(f"{kind} primitive, step {n} ({step.direction}), part {k + 1} (tenslab policy primitive)",))
            rows.append({"step": n, "direction": step.direction, "policy": pol.name,
                         "base": common.nodes_json(robot, pol.base, num), "axis": common.nodes_json(robot, pol.axis, num),
                         "heuristic_m": rep.value, **common.landing_json(robot, rep.landing, num),
                         "actuated_edges": common.actuated_json(robot, pol, num),
                         "file": str(path) if path else None})
    if as_json:
        common.emit_json({"robot": robot.name, "numbering": num, "primitive": kind, "complete": result.complete,
                          "message": result.message, "steps": rows})
    else:
        click.echo(f"{kind} primitive of {robot.name} from {first.name}: {result.message}")
        for row in rows:
            seq = " -> ".join(str(p) for p in row["landing"])
            click.echo(f"  {row['step']:>2} {row['direction']:>8} base {str(row['base']):<16} axis {str(row['axis']):<9} "
                       f"h {row['heuristic_m'] * 100:+6.2f} cm  {seq}")
        if output_dir:
            click.echo(f"wrote {len(rows)} policy files to {output_dir}")
    if not result.complete:
        raise SystemExit(1)


@policy.command()
@POLICY_ARG
@click.option("--base", metavar="NODES", help='Polygon to start standing on, e.g. "2 7 9" (default: the policy\'s base).')
@click.option("--friction", type=float, default=0.8, show_default=True, help="Floor friction coefficient (>= 0).")
@click.option("--ramp-s", type=float, default=5.0, show_default=True,
              help="Seconds over which the actuation goes linearly from the neutral to the policy (> 0).")
@click.option("--settle-s", type=float, default=4.0, show_default=True, help="Seconds simulated after the ramp.")
@click.option("--recover-s", type=float, default=None, metavar="S",
              help="Recovery stage: as soon as it leaves the start base (tips), back to the neutral over S seconds.")
@click.option("--rod-contact/--no-rod-contact", default=True, show_default=True,
              help="Rods collide with each other (the solver's model has no rod contact).")
@click.option("--progress/--no-progress", default=None, help="Progress bar on stderr (default: when stderr is a terminal).")
@common.numbering_option
@common.json_option
def roll(policy_file, base, friction, ramp_s, settle_s, recover_s, rod_contact, progress, numbering, as_json):
    """Simulate the step in the MuJoCo plant: where does the robot land, with its momentum?

    The robot stands at its neutral on the base under gravity, the actuation is ramped to the
    policy over --ramp-s and held for --settle-s. Printed: the polygons it stood on in turn,
    where it rests, rolls, distance its centre of mass travelled, the largest tension, and
    the quasi-static landing (`tenslab policy predict`) beside it. docs/rolling.md compares both
    for every shipped policy.

    \b
    Examples:
      tenslab policy roll table2-mgmc-co
      tenslab policy roll table1-co --friction 0.3 --ramp-s 1 --json
    """
    import contextlib
    import sys

    from ..physics.rolling import RollSettings, check_roll_inputs
    from ..policies.replay import replay

    check_roll_inputs(friction, ramp_s, settle_s, recover_s)
    pol = common.load_policy_arg(policy_file)
    robot, num = pol.robot, numbering or pol.numbering
    start = common.parse_polygon(robot, base, num) if base else None
    quasi = replay(pol).landing
    start = start or pol.base or quasi.polygons[0]
    show = sys.stderr.isatty() if progress is None else progress
    total = 0.5 + ramp_s + settle_s
    bar = click.progressbar(length=int(total * 100), label=f"rolling {pol.name}", file=sys.stderr) \
        if show else contextlib.nullcontext()
    with bar:
        done = [0]

        def update(seconds):
            step = int(seconds * 100) - done[0]
            done[0] += step
            bar.update(step)
        settings = RollSettings(friction, ramp_s, settle_s, recover_s, rod_contact)
        result = settings.roll(pol, start, progress=update if show else None)
    nodes = lambda p: common.nodes_json(robot, p, num)  # noqa: E731
    out = {"robot": robot.name, "policy": pol.name, "numbering": num, "friction": friction, "ramp_s": ramp_s,
           "settle_s": settle_s, "recover_s": recover_s, "rod_contact": rod_contact,
           **result.summary(robot, nodes), "expected_landing": None if pol.landing is None else nodes(pol.landing),
           "lands_as_file": None if pol.landing is None else result.lands_on(pol.landing),
           "quasi_static_landing": [nodes(p) for p in quasi.polygons]}
    if as_json:
        common.emit_json(out)
        return
    kinds = [k or "not an outer polygon" for k in out["base_kinds"]]
    click.echo(f"{pol.name} on the plant (friction {friction:g}, ramp {ramp_s:g} s, settle {settle_s:g} s): "
               f"{result.rolls} roll(s), " + (f"at rest on {out['rest_base']}" if result.at_rest else
                                             f"not at rest (touching the floor: {out['final_contact']})"))
    for n, (b, kind) in enumerate(zip(out["bases"], kinds)):
        click.echo(f"  {'start' if n == 0 else n:>5} {str(b):<20} {kind}")
    if pol.landing is not None:
        click.echo(f"lands where the file says ({out['expected_landing']}): {'yes' if out['lands_as_file'] else 'NO'}")
    click.echo(("tips off its start base %.2f s after the ramp began" % result.tip_s) if result.tip_s is not None
               else "does not leave its start base")
    click.echo(f"distance travelled {result.distance_m * 100:.1f} cm; largest tension {result.max_tension_N:.1f} N; "
               f"{result.sim_seconds:.1f} s simulated in {result.wall_seconds:.1f} s")
    click.echo(f"quasi-static landing: {' -> '.join(str(p) for p in out['quasi_static_landing'])}"
               + (f"; the file expects {out['expected_landing']}" if pol.landing else ""))


@policy.command("list")
def list_cmd():
    """List the shipped policies."""
    from ..policies import load_policy, shipped_policies
    for name in shipped_policies():
        pol = load_policy(name)
        click.echo(f"{name:<26} {pol.robot.name:<11} {pol.step or '-':<3} {pol.description}")


for _cmd in (show, check, predict, map_cmd, primitive, roll):
    _cmd.help = (_cmd.help or "") + "\n\n" + POLICY_HELP
