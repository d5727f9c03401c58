"""Options and output shared by the commands: robots, policies, lengths, the JSON shape."""

from __future__ import annotations

import json
import sys

import click

from ..errors import TenslabError

ROBOT_HELP = "Robot: a shipped name (six-rod, twelve-rod) or a robot .toml file."
NUMBERING_HELP = "Node numbering of edges and polygons in input and output (default: the robot's own)."


def robot_option(required=True):
    return click.option("--robot", "robot_name", required=required, metavar="ROBOT", help=ROBOT_HELP)


numbering_option = click.option("--numbering", default=None, metavar="NAME", help=NUMBERING_HELP)
def accuracy_options(fn):
    """--accuracy preset plus --tol / --max-iter overrides, for every command that relaxes."""
    fn = click.option("--max-iter", type=int, default=None, help="Solver iteration budget (overrides --accuracy).")(fn)
    fn = click.option("--tol", type=float, default=None,
                      help="Solver tolerance: largest residual force on any node, N (overrides --accuracy).")(fn)
    return click.option("--accuracy", type=click.Choice(["fast", "balanced", "precise"]), default="balanced",
                        show_default=True,
                        help="Solver preset trading speed for accuracy (see docs/solver-accuracy.md).")(fn)


def solver_options(accuracy, tol, max_iter) -> dict:
    from ..relax.presets import solver_options as options
    return options(accuracy, tol, max_iter)


json_option = click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON (SI units).")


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
            "seconds": float(result._batch.seconds if seconds is None else seconds)}


def edges_json(robot, result, numbering=None) -> dict:
    return {robot.edge_name(e, numbering): {
        "d_m": float(result.d[e]), "length_m": float(result.lengths[e]),
        "spring_length_m": float(result.spring_lengths[e]), "tension_N": float(result.tensions[e]),
        "slack": bool(result.slack[e])} for e in range(robot.n_edges)}


def emit_json(obj) -> None:
    json.dump(obj, sys.stdout, indent=1, allow_nan=False)
    sys.stdout.write("\n")
