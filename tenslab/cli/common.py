"""Options and output shared by the commands: robots, policies, lengths, the JSON shape."""

from __future__ import annotations

import functools
import json
import math
import sys

import click

from ..errors import TenslabError
from ..relax.options import PRESETS
from .ranges import RANGES, in_range  # noqa: F401 (the commands' callback=common.in_range)

ROBOT_HELP = "Robot: a shipped name (six-rod, twelve-rod) or a robot .toml file."
NUMBERING_HELP = "Node numbering of edges and polygons in input and output (default: the robot's own)."


def robot_option(required=True):
    return click.option("--robot", "robot_name", required=required, metavar="ROBOT", help=ROBOT_HELP)


numbering_option = click.option("--numbering", default=None, metavar="NAME", help=NUMBERING_HELP)
def accuracy_options_with(default: str):
    """--accuracy preset (default `default`) plus --tol / --max-iter overrides, handed to the
    command as one `options` argument (a SolverOptions): resolved here, where the user speaks."""
    def decorate(command):
        @functools.wraps(command)
        def fn(*args, accuracy, tol, max_iter, **kwargs):
            return command(*args, options=solver_options(accuracy, tol, max_iter), **kwargs)

        fn = click.option("--max-iter", type=int, default=None, help="Solver iteration budget (overrides --accuracy).")(fn)
        fn = click.option("--tol", type=float, default=None,
                          help="Solver tolerance: largest residual force on any node, N (overrides --accuracy).")(fn)
        presets = ", ".join(f"{name} {tol:.0e} N" for name, (tol, _) in PRESETS.items()).replace("e-0", "e-")
        return click.option("--accuracy", type=click.Choice(list(PRESETS)), default=default,
                            show_default=True,
                            help=f"Solver preset trading speed for accuracy: {presets} "
                                 "(measured errors: docs/solver-accuracy.md).")(fn)
    return decorate


accuracy_options = accuracy_options_with("balanced")  # for every command that relaxes
FLAGS = {"accuracy": "--accuracy", "tol": "--tol", "max_iter": "--max-iter"}


def solver_options(accuracy, tol, max_iter):
    """The SolverOptions of --accuracy, --tol and --max-iter; an error names the flag."""
    from ..relax.options import SolverOptions, SolverOptionsError
    try:
        return SolverOptions.resolve(accuracy, tol, max_iter)
    except SolverOptionsError as exc:
        raise TenslabError(FLAGS[exc.option] + str(exc).removeprefix(exc.option)) from None


json_option = click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON (SI units).")


calibration_serial_option = click.option(
    "--calibration-serial", metavar="SERIAL",
    help="Apply the calibration on the robot of this firmware serial although it was made on another (on purpose).")


def check_calibration_serial(cal, serial: str, on_purpose: str | None) -> None:
    """A calibration made on another robot is refused, naming both serials and --calibration-serial."""
    from ..calibration.files import check_serial
    check_serial(cal, serial, on_purpose, "give --calibration-serial {serial}")


def load_robot_arg(name):
    from ..robots import load_robot
    return load_robot(name)


def parse_assignments_cm(robot, items, numbering=None, what="--lengths"):
    """["1-5=29.1", ...] (cm) -> {edge index: metres}; TenslabError naming the bad item."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise TenslabError(f"{what}: {item!r} is not EDGE=CM (e.g. 1-5=29.1)")
        try:
            cm = float(value)
        except ValueError:
            raise TenslabError(f"{what}: {item!r}: {value!r} is not a number of cm") from None
        e = robot.parse_edge(name, numbering)
        metres = cm / 100.0
        if not robot.d_min[e] - 1e-12 <= metres <= robot.d_max[e] + 1e-12:
            raise TenslabError(f"{what}: {item!r}: {cm} cm is outside the range of edge {name} "
                               f"[{robot.d_min[e] * 100:g}, {robot.d_max[e] * 100:g}] cm")
        out[e] = metres
    return out


def solver_json(result, seconds=None) -> dict:
    return {"converged": result.converged, "status": result.status, "message": result.message,
            "iterations": int(result.iterations), "resets": int(result.resets),
            "residual_N": float(result.residual), "rod_error_m": float(result.rod_error),
            "dt_s": float(result.dt), "dt_bound_s": float(result.dt_bound),
            "slack_springs": result.n_slack, "unique": result.unique,
            "seconds": float(result.seconds if seconds is None else seconds)}


def edges_json(robot, result, numbering=None) -> dict:
    return {robot.edge_name(e, numbering): {
        "d_m": float(result.d[e]), "length_m": float(result.lengths[e]),
        "spring_length_m": float(result.spring_lengths[e]), "tension_N": float(result.tensions[e]),
        "slack": bool(result.slack[e])} for e in range(robot.n_edges)}


def emit_json(obj) -> None:
    json.dump(obj, sys.stdout, indent=1, allow_nan=False)
    sys.stdout.write("\n")


# -- polygons, heuristic, landing, policies ----------------------------------------------------
def parse_nodes(robot, text, numbering=None, what="--base", size=None) -> tuple[int, ...] | None:
    """"0 8 9" or "0,8,9" (labels in `numbering`) -> node indices; None for None."""
    if text is None:
        return None
    parts = str(text).replace(",", " ").split()
    if not parts or not all(p.lstrip("-").isdigit() for p in parts):
        raise TenslabError(f"{what}: {text!r} is not a list of node labels like \"0 8 9\"")
    if size is not None and len(parts) != size:
        raise TenslabError(f"{what}: {text!r}: expected {size} node labels")
    try:
        return tuple(robot.node(int(p), numbering) for p in parts)
    except TenslabError as exc:
        raise TenslabError(f"{what}: {exc}") from None


def parse_polygon(robot, text, numbering=None, what="--base") -> tuple[int, ...]:
    """A polygon the robot can stand on, as parse_nodes reads it; TenslabError for any other
    set of nodes (two nodes are no base: the plant would start from a shape that cannot stand)."""
    nodes = parse_nodes(robot, text, numbering, what)
    if robot.polygon_type(nodes) is None:
        raise TenslabError(f"{what}: {text!r} is not one of {robot.name}'s polygons "
                           f"({', '.join(robot.polygons)}; tenslab policy show lists a policy's)")
    return nodes


def nodes_json(robot, nodes, numbering=None) -> list[int] | None:
    return None if nodes is None else [robot.label(int(v), numbering) for v in nodes]


def heuristic_json(robot, heuristic, i=0, numbering=None) -> dict:
    value = float(heuristic.value[i])
    return {"value_m": value if math.isfinite(value) else None, "base": nodes_json(robot, heuristic.base(i), numbering),
            "axis": nodes_json(robot, heuristic.axis(i), numbering),
            "gcom_m": [float(v) for v in heuristic.gcom[i]],
            "gcom_frame": "x along the axis from its first node (origin: axis midpoint), y into the base polygon"}


def landing_json(robot, landing, numbering=None) -> dict:
    return {"landing": [nodes_json(robot, p, numbering) for p in landing.polygons],
            "landing_kinds": list(landing.kinds), "landing_axes": [nodes_json(robot, a, numbering) for a in landing.axes],
            "landing_margins_m": list(landing.margins), "at_rest": landing.at_rest,
            "step_sequence": landing.step_name(robot), "landing_message": landing.message}


def actuated_json(robot, policy, numbering=None) -> dict:
    return {robot.edge_name(e, numbering): d for e, d in policy.actuated_edges().items()}


def replay_json(replay, numbering=None) -> dict:
    """The `tenslab relax --json` shape, extended with the heuristic, landing and actuated edges."""
    policy, robot = replay.policy, replay.policy.robot
    return {"robot": robot.name, "numbering": numbering or robot.numbering, "policy": policy.name,
            "step": policy.step, "expected_landing": nodes_json(robot, policy.landing, numbering),
            "heuristic": heuristic_json(robot, replay.heuristic, 0, numbering),
            "heuristic_min_over_type": heuristic_json(robot, replay.heuristic_min, 0, numbering),
            **landing_json(robot, replay.landing, numbering),
            "actuated_edges": actuated_json(robot, policy, numbering),
            "edges": edges_json(robot, replay.result, numbering), **replay.energies(),
            "solver": solver_json(replay.result), "problems": replay.problems()}


def load_policy_arg(name, robot=None):
    from ..policies import load_policy
    return load_policy(name, robot)


def echo_replay(replay, numbering=None, edges=False) -> None:
    """A person's view of a replayed policy: heuristic, landing, actuation, energies, solver."""
    policy, robot = replay.policy, replay.policy.robot
    num = numbering or robot.numbering
    h = replay.heuristic
    click.echo(f"{policy.name}: {robot.name}, step {policy.step or '-'}, numbering {num}")
    click.echo(f"heuristic: {h.value[0] * 100:+.2f} cm on base {nodes_json(robot, h.base(0), num)} "
               f"axis {nodes_json(robot, h.axis(0), num)}; GCoM ({h.gcom[0, 0] * 100:+.2f}, {h.gcom[0, 1] * 100:+.2f}) cm")
    m = replay.heuristic_min
    click.echo(f"lowest over the base type: {m.value[0] * 100:+.2f} cm on base {nodes_json(robot, m.base(0), num)} "
               f"axis {nodes_json(robot, m.axis(0), num)}")
    seq = " -> ".join(str(nodes_json(robot, p, num)) for p in replay.landing.polygons)
    click.echo(f"landing ({replay.landing.step_name(robot)}): {seq}; {replay.landing.message}")
    if policy.landing is not None:
        click.echo(f"expected landing: {nodes_json(robot, policy.landing, num)}")
    off = actuated_json(robot, policy, num)
    click.echo(f"actuated edges (off the {policy.neutral_d[0] * 100:g} cm neutral): " +
               (", ".join(f"{k}={v * 100:.1f}" for k, v in off.items()) if off else "none"))
    if edges:
        r = replay.result
        click.echo(f"{'edge':>7} {'d cm':>6} {'length cm':>10} {'tension N':>10}")
        for e in range(robot.n_edges):
            click.echo(f"{robot.edge_name(e, num):>7} {r.d[e] * 100:6.1f} {r.lengths[e] * 100:10.2f} {r.tensions[e]:10.2f}")
    en = replay.energies()
    # the energy stored in the springs; the paper's one-member-per-edge convention (~1880 J at the
    # six-rod's neutral: not an energy the robot holds) is in --json only (docs/solver.md "Energy conventions")
    click.echo(f"potential energy: {en['energy_J']['springs']:.3f} J in the springs; actuation energy "
               f"{en['actuation_energy_J']['springs']:+.3f} J (--json: also the paper's per-edge convention)")
    click.echo(f"solver: {replay.result.message}")
