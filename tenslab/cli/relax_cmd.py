"""`tenslab relax`: predict a robot's shape and edge lengths for one actuation."""

from __future__ import annotations

import csv
from pathlib import Path

import click

from ..errors import TenslabError
from . import common


@click.command()
@common.robot_option(required=False)
@click.option("--policy", metavar="POLICY", help="A shipped policy name (e.g. table2-mgmc-co) or a policy .toml file.")
@click.option("--lengths", multiple=True, metavar="EDGE=CM",
              help="Set an edge's actuation in cm, e.g. --lengths 1-5=29.1 1-6=25 (after --policy, overrides it).")
@click.argument("more_lengths", nargs=-1, metavar="[EDGE=CM]...")
@click.option("--compare", metavar="FILE.csv",
              help="CSV with columns edge, measured_cm (and optionally simulated_cm, the paper's): "
                   "adds measured length and error % relative to the prediction, as the paper's Table 3. "
                   "'table3' is the paper's Table 3, shipped.")
@click.option("--calibration", "calibration_path", metavar="CAL.toml", type=click.Path(dir_okay=False),
              help="Predict with a calibration file's springs (tenslab calibrate); lengths are true actuator "
                   "lengths, as a driver that loaded the calibration commands them.")
@click.option("--nominal-driver", is_flag=True,
              help="With --calibration: the lengths are commanded through the driver's uncorrected conversions; "
                   "predict for the true lengths the calibration says they give (zero offsets, gains).")
@click.option("--physics", default="relax", show_default=True, metavar="relax|mujoco",
              help="relax: tenslab's solver (PAPER.md eqs 3-14); mujoco: the MuJoCo plant's damped rest shape "
                   "in zero gravity, no floor, rod contact as --rod-contact says (the same model from another engine, "
                   "docs/solver-accuracy.md).")
@click.option("--rod-contact/--no-rod-contact", default=None,
              help="Rods as capsules of the robot file's rod radius that cannot pass through each other (the "
                   "solver's rod contact scene term; on the plant, MuJoCo's). Default: as the robot needs it, on "
                   "where two rods overlap in its file's geometries or its neutral shape (the twelve-rod), off "
                   "elsewhere (the six-rod). The closest pair of rods is reported, surface to surface "
                   "(closest_rod_gap_m; negative: they pass through each other).")
@common.numbering_option
@common.accuracy_options
@common.json_option
def relax(robot_name, policy, lengths, more_lengths, compare, calibration_path, nominal_driver, physics, rod_contact,
          numbering, options, as_json):
    """Relax the robot for an actuation and print each edge's predicted length.

    \b
    Examples:
      tenslab relax --robot six-rod --policy table2-mgmc-co
      tenslab relax --robot six-rod --policy table2-mgmc-co --compare table3
      tenslab relax --robot six-rod --lengths 1-5=25 2-7=20 --json

    Without --policy every edge starts at the robot's neutral.
    """
    from ..model import Model
    from ..relax.energy import actuation_energies, energies
    from ..relax.scene import FORM_FINDING, closest_rod_gap, with_rod_contact

    if physics not in ("relax", "mujoco"):
        raise TenslabError(f"--physics {physics!r} is not one of relax, mujoco")

    robot, d, neutral_d, x0, label = _actuation(robot_name, policy, [*lengths, *more_lengths], numbering)
    if nominal_driver and not calibration_path:
        raise TenslabError("--nominal-driver needs --calibration")
    model = Model.load(robot, calibration=calibration_path, options=options)
    scene = with_rod_contact(FORM_FINDING, model.physical, rod_contact)
    batch = model.relax(d, x0, commanded=nominal_driver, physics=physics, scene=scene)
    neutral = model.relax(neutral_d, x0, commanded=nominal_driver, physics=physics, scene=scene)
    robot = model.physical
    gap, pair = closest_rod_gap(robot, batch[0].positions)
    result = batch[0]
    energy = {k: float(v[0]) for k, v in energies(batch).items()}
    actuation = {k: float(v[0]) for k, v in actuation_energies(batch, neutral).items()}
    comparison = _read_compare(_compare_path(compare), robot, numbering) if compare else None

    if as_json:
        out = {"robot": robot.name, "numbering": numbering or robot.numbering, "policy": label,
               "edges": common.edges_json(robot, result, numbering),
               "energy_J": energy, "actuation_energy_J": actuation, "solver": common.solver_json(result)}
        if model.calibration is not None:  # the calibration's identity (issue 11: no longer a robot-name suffix)
            out["calibration"] = model.manifest_entry(calibration_path)
        out.update(rod_contact=scene.rod_contact, closest_rod_gap_m=gap,
                   closest_rods=[common.nodes_json(robot, robot.rods[r], numbering) for r in pair])
        if comparison:
            for name, row in comparison.items():
                out["edges"][name].update(_compare_fields(row, result.lengths[robot.parse_edge(name, numbering)]))
        common.emit_json(out)
    else:
        _print_table(robot, result, numbering, label, comparison, energy, actuation, model.manifest_entry())
        rods = " and ".join("-".join(str(n) for n in common.nodes_json(robot, robot.rods[r], numbering)) for r in pair)
        click.echo(f"rod contact {'on' if scene.rod_contact else 'off'}: closest rods {rods}, "
                   f"{gap * 1000:.2f} mm apart surface to surface" + (" (they overlap)" if gap < 0 else ""))
    if not result.converged:
        raise SystemExit(1)


def _actuation(robot_name, policy, assignments, numbering):
    """The robot, actuation vector, its neutral, start geometry and a label for the output."""
    robot = common.load_robot_arg(robot_name) if robot_name else None
    if policy:
        from ..policies import load_policy
        pol = load_policy(policy, robot)
        robot, d, neutral_d, x0, label = pol.robot, pol.d.copy(), pol.neutral_d, pol.start_positions, pol.name
    elif robot is None:
        raise TenslabError("give --robot (six-rod, twelve-rod or a robot file) or --policy")
    else:
        d, neutral_d, x0, label = robot.d_neutral.copy(), robot.d_neutral, None, None
    items = [part for item in assignments for part in item.replace(",", " ").split()]
    for e, metres in common.parse_assignments_cm(robot, items, numbering).items():
        d[e] = metres
    return robot, d, neutral_d, x0, label


def _compare_path(text: str) -> Path:
    from ..experiments import DATA
    return DATA / "table3-edge-lengths.csv" if text == "table3" else Path(text)


def _read_compare(path: Path, robot, numbering):
    """{edge name: {"measured_cm": .., "simulated_cm": ..}} from a Table-3 style CSV."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise TenslabError(f"--compare {path}: cannot read: {exc.strerror}") from None
    if not rows or not {"edge", "measured_cm"} <= set(rows[0]):
        raise TenslabError(f"--compare {path}: needs columns 'edge' and 'measured_cm' "
                           f"(found {', '.join(rows[0]) if rows else 'no rows'})")
    out = {}
    for n, row in enumerate(rows, start=2):
        try:
            e = robot.parse_edge(row["edge"], numbering)
            values = {key: float(row[key]) for key in ("measured_cm", "simulated_cm") if row.get(key, "") != ""}
        except (TenslabError, ValueError) as exc:
            raise TenslabError(f"--compare {path}, line {n}: {exc}") from None
        out[robot.edge_name(e, numbering)] = values
    return out


def _compare_fields(row, predicted_m):
    from ..runner.compare import error_percent
    fields = {"measured_m": row["measured_cm"] / 100.0,
              "error_percent": float(error_percent(row["measured_cm"] / 100.0, predicted_m))}
    if "simulated_cm" in row:
        fields["paper_simulated_m"] = row["simulated_cm"] / 100.0
    return fields


def _print_table(robot, result, numbering, label, comparison, energy, actuation, calibration=None):
    title = f"{robot.name} ({numbering or robot.numbering})" + (f", policy {label}" if label else "")
    if calibration:
        title += f", calibration {Path(calibration['path']).name} (sha256 {calibration['sha256'][:8]})"
    click.echo(title)
    head = f"{'edge':>7} {'d cm':>6} {'length cm':>10} {'tension N':>10} {'slack':>5}"
    if comparison:
        head += f" {'paper cm':>9} {'measured cm':>12} {'error %':>8}"
    click.echo(head)
    errors = []
    for e in range(robot.n_edges):
        name = robot.edge_name(e, numbering)
        line = (f"{name:>7} {result.d[e] * 100:6.1f} {result.lengths[e] * 100:10.2f} "
                f"{result.tensions[e]:10.2f} {'yes' if result.slack[e] else 'no':>5}")
        row = comparison.get(name) if comparison else None
        if row:
            fields = _compare_fields(row, result.lengths[e])
            errors.append(fields["error_percent"])
            paper = f"{row['simulated_cm']:9.1f}" if "simulated_cm" in row else f"{'':9}"
            line += f" {paper} {row['measured_cm']:12.1f} {fields['error_percent']:8.2f}"
        click.echo(line)
    if errors:
        click.echo(f"error % (|measured - predicted| / predicted): max {max(errors):.2f}, "
                   f"mean {sum(errors) / len(errors):.2f} over {len(errors)} edges")
    click.echo(f"potential energy: {energy['springs']:.3f} J (springs), {energy['paper_edge']:.3f} J (paper_edge)")
    click.echo(f"actuation energy: {actuation['springs']:+.3f} J (springs), {actuation['paper_edge']:+.3f} J (paper_edge)")
    click.echo(f"solver: {result.message}; rod error {result.rod_error:.1e} m")
    if not result.unique:
        click.echo("warning: the equilibrium is not unique (a zero-stiffness mode: slack springs); "
                   "the shape shown is one of many")
