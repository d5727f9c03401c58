"""`tenslab policy show|check|predict|map|primitive|list`: inspect and move policy files."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from . import common
from . import main

POLICY_ARG = click.argument("policy_file", metavar="POLICY")


def replay_options(f):
    """POLICY, --numbering, --tol, --max-iter, --json: what every replaying command takes."""
    for option in (common.json_option, common.accuracy_options, common.numbering_option, POLICY_ARG):
        f = option(f)
    return f
POLICY_HELP = ("POLICY is a policy .toml file or a shipped policy: table1-co, table1-oc, table1-oo, table1-pd, "
               "table1-dp, table2-mgmc-co, table4-mgmc-pd, table4-mgmc-dp, neutral-six-rod, "
               "neutral-twelve-rod-16cm, neutral-twelve-rod-12cm.")


@main.group()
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
def check(policy_file, numbering, options, as_json):
    """Check a policy: it loads, its relaxation converges, its heuristic is <= 0, and it is
    predicted to land where the file says. Exit status 1 if any of this fails."""
    rep, num = _replayed(policy_file, numbering, options)
    problems = rep.problems()
    if as_json:
        common.emit_json({**common.replay_json(rep, num), "ok": not problems})
    else:
        common.echo_replay(rep, num)
        click.echo("ok" if not problems else "problems:\n" + "\n".join(f"  - {p}" for p in problems))
    if problems:
        raise SystemExit(1)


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


@policy.command("list")
def list_cmd():
    """List the shipped policies."""
    from ..policies import load_policy, shipped_policies
    for name in shipped_policies():
        pol = load_policy(name)
        click.echo(f"{name:<26} {pol.robot.name:<11} {pol.step or '-':<3} {pol.description}")


for _cmd in (show, check, predict, map_cmd, primitive):
    _cmd.help = (_cmd.help or "") + "\n\n" + POLICY_HELP
