"""`tenslab search greedy|mgmc`: compute a policy for a step."""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path

import click

from ..errors import TenslabError
from . import common

# The paper's MGMC settings (docs/paper.md "Multi-generation Monte Carlo"), by the robot's
# kind of edge: six-rod CO 30 generations x 500 samples; twelve-rod PD and DP 25 x 100.
PAPER_MGMC = {"linear-actuator": (30, 500), "spool": (25, 100)}


@click.group()
def search():
    """Search a policy for a step: greedy (binary actuation) or MGMC (Monte Carlo).

    The heuristic is scored on --base/--axis if given, else minimised over every polygon of
    the step's base type and each side leading to the landing type. Polygons and edges are
    in --numbering (default: the robot's own); --json output is in SI units.
    """


def search_options(f, accuracy="balanced"):
    for option in reversed([
        common.robot_option(),
        click.option("--step", required=True, metavar="STEP", help="Step type: CO, OC, OO (six-rod), PD, DP (twelve-rod)."),
        click.option("--base", metavar="NODES", help='Fixed base polygon, e.g. "0 8 9".'),
        click.option("--axis", metavar="A B", help='Fixed rotation axis, a side of --base, e.g. "8 9".'),
        common.numbering_option,
        click.option("--neutral-cm", type=float, callback=common.in_range, help="Length every unit starts from, cm."),
        click.option("--start-geometry", metavar="NAME", help="Robot geometry the relaxations start from."),
        click.option("--mirror-pairs/--all-edges", default=None,
                     help="Actuate an edge and its mirror image together (default: on for spool robots, as the paper)."),
        click.option("--out", "out", metavar="PREFIX", help="Write PREFIX.toml (the policy) and, for MGMC, .csv and .png."),
        common.accuracy_options_with(accuracy),
        common.json_option,
    ]):
        f = option(f)
    return f


def _setup(robot_name, step, base, axis, numbering, neutral_cm):
    robot = common.load_robot_arg(robot_name)
    if numbering is not None:
        robot.label(0, numbering)  # unknown numbering -> a clear error now
    if step not in robot.steps:
        raise TenslabError(f"--step: unknown step type {step!r} for {robot.name} (step types: {', '.join(robot.steps)})")
    base_nodes = common.parse_nodes(robot, base, numbering, "--base")
    axis_nodes = common.parse_nodes(robot, axis, numbering, "--axis", size=2)
    if axis_nodes is not None and base_nodes is None:
        raise TenslabError("--axis needs --base")
    neutral = None if neutral_cm is None else neutral_cm / 100.0
    return robot, dict(base=base_nodes, axis=axis_nodes, neutral=neutral, numbering=numbering)


def _report(result, numbering, options, extra) -> dict:
    from ..policies.replay import replay
    rep = replay(result.policy, options.for_report())
    return {**common.replay_json(rep, numbering), **extra}, rep


def _write_policy(result, out, numbering, comment):
    from ..policies.files import write_policy
    path = Path(f"{out}.toml")
    write_policy(result.policy, path, numbering, comments=(comment,))
    return path


@search.command()
@search_options
@click.option("--cold-start", is_flag=True, help="Relax every child from the start geometry, not its parent's equilibrium.")
@click.option("--max-evaluations", type=int, callback=common.in_range, default=20_000, show_default=True,
              help="Give up after this many relaxations.")
def greedy(robot_name, step, base, axis, numbering, neutral_cm, start_geometry, mirror_pairs, out, options,
           as_json, cold_start, max_evaluations):
    """Greedy best-first search: fully actuate one more edge (or mirror pair) per expansion.

    \b
    Examples:
      tenslab search greedy --robot six-rod --step CO --base "0 8 9" --numbering fig5
      tenslab search greedy --robot twelve-rod --step PD --base "2 4 6 8" --axis "2 8"
    """
    from ..policies.greedy import greedy as run

    robot, where = _setup(robot_name, step, base, axis, numbering, neutral_cm)
    result = run(robot, step, start_geometry=start_geometry, mirror_pairs=mirror_pairs, warm_start=not cold_start,
                 max_evaluations=max_evaluations, name=Path(out).name if out else None,
                 **where, options=options)
    num = numbering or robot.numbering
    units = result.space.units
    order = [" ".join(robot.edge_name(e, num) for e in units[u]) for u in result.order]
    search_info = {"kind": "greedy", "found": result.found, "evaluations": result.evaluations,
                   "evaluations_one_by_one": result.evaluations_one_by_one, "non_converged": result.non_converged,
                   "expansions": result.expansions, "order": order, "mirror_pairs": result.space.mirror_pairs,
                   "search_value_m": result.search_value, "seconds": result.seconds}
    path = _write_policy(result, out, num, f"tenslab search greedy --step {step}: {result.evaluations} evaluations "
                                           f"({result.evaluations_one_by_one} one by one)") if out and result.found else None
    out_json, rep = _report(result, num, options, {"evaluations": result.evaluations, "search": search_info,
                                                         "output": str(path) if path else None})
    if as_json:
        common.emit_json(out_json)
    else:
        common.echo_replay(rep, num)
        click.echo(f"greedy: {'found' if result.found else 'NOT found'} after {result.evaluations} evaluations "
                   f"({result.evaluations_one_by_one} one by one, {result.non_converged} not converged, "
                   f"{result.expansions} expansions, {result.seconds:.3f} s); actuated in order: {', '.join(order) or 'none'}")
        if path:
            click.echo(f"wrote {path}")
    if not result.found:
        raise click.ClickException(f"no policy with heuristic <= 0 within {result.evaluations} evaluations "
                                   f"(best {result.value * 100:+.2f} cm)")


@search.command()
@functools.partial(search_options, accuracy="fast")  # 15,000 relaxations; fast's heuristic error <= 0.04 mm
@click.option("--generations", type=int, callback=common.in_range,
              help="Generations (default: the paper's, 30 for a linear-actuator robot such as the six-rod, 25 for a "
                   "spool robot such as the twelve-rod).")
@click.option("--samples", type=int, callback=common.in_range,
              help="Samples per generation (default: the paper's, 500 linear-actuator, 100 spool).")
@click.option("--delta-cm", type=float, callback=common.in_range, default=1.0, show_default=True,
              help="Half-width of later generations' sampling, cm.")
@click.option("--seed", type=int, callback=common.in_range, default=1, show_default=True,
              help="Random seed: a run is reproducible from it.")
@click.option("--progress/--no-progress", default=None, help="Progress bar on stderr (default: when stderr is a terminal).")
def mgmc(robot_name, step, base, axis, numbering, neutral_cm, start_geometry, mirror_pairs, out, options,
         as_json, generations, samples, delta_cm, seed, progress):
    """Multi-generation Monte Carlo: sample around the best actuation so far.

    Writes PREFIX.toml (the best policy), PREFIX.csv (per-generation min, mean, std of the
    heuristic) and PREFIX.png (the heuristic per generation); PREFIX defaults to
    searches/mgmc-STEP-seedSEED (the folder searches/ is created in the working folder,
    as runs/ is for `tenslab run`).

    --generations and --samples default to the paper's settings for the robot's kind
    (30 x 500 for the six-rod, 25 x 100 for the twelve-rod).

    \b
    Example:
      tenslab search mgmc --robot six-rod --step CO --seed 1
      tenslab search mgmc --robot twelve-rod --step PD --generations 25 --samples 100 --delta-cm 1 --seed 1
    """
    import sys

    from ..policies.mgmc import mgmc as run
    from ..policies.mgmc import plot_stats, write_stats_csv

    robot, where = _setup(robot_name, step, base, axis, numbering, neutral_cm)
    paper_generations, paper_samples = PAPER_MGMC[robot.edge_kind]
    generations = paper_generations if generations is None else generations
    samples = paper_samples if samples is None else samples
    num = numbering or robot.numbering
    out = out or str(Path("searches") / f"mgmc-{step.lower()}-seed{seed}")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    show = sys.stderr.isatty() if progress is None else progress
    bar = click.progressbar(length=generations, label=f"MGMC {step} {generations}x{samples}", file=sys.stderr) \
        if show else contextlib.nullcontext()
    with bar:
        update = (lambda j: bar.update(1)) if show else None
        result = run(robot, step, generations=generations, samples=samples, delta=delta_cm / 100.0, seed=seed,
                     start_geometry=start_geometry, mirror_pairs=mirror_pairs, name=Path(out).name, progress=update,
                     **where, options=options)
    path = _write_policy(result, out, num, f"tenslab search mgmc --step {step} --generations {generations} --samples "
                                           f"{samples} --delta-cm {delta_cm:g} --seed {seed}: heuristic "
                                           f"{result.value * 100:+.2f} cm")
    csv_path, png_path = Path(f"{out}.csv"), Path(f"{out}.png")
    write_stats_csv(result, csv_path)
    plot_stats(result, png_path)
    stats = [{k: (int(v[j]) if k in ("generation", "non_converged") else float(v[j])) for k, v in result.stats.items()}
             for j in range(generations)]
    search_info = {"kind": "mgmc", "generations": generations, "samples": samples, "delta_m": delta_cm / 100.0,
                   "seed": seed, "evaluations": result.evaluations, "non_converged": result.non_converged,
                   "mirror_pairs": result.space.mirror_pairs, "seconds": result.seconds, "per_generation": stats}
    out_json, rep = _report(result, num, options, {
        "evaluations": result.evaluations, "search": search_info,
        "output": {"policy": str(path), "csv": str(csv_path), "plot": str(png_path)}})
    if as_json:
        common.emit_json(out_json)
    else:
        common.echo_replay(rep, num)
        click.echo(f"MGMC: {result.evaluations} evaluations ({result.non_converged} not converged) in "
                   f"{result.seconds:.2f} s; wrote {path}, {csv_path}, {png_path}")
