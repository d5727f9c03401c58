"""`tenslab search greedy|mgmc`: compute a policy for a step."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from pathlib import Path

import click
import numpy as np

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
        click.option("--rod-contact/--no-rod-contact", default=False, show_default=True,
                     help="Score shapes whose rods cannot pass through each other (the solver's rod-contact scene, "
                          "as the plant has; the full model, not the mirror half). Off: the paper's model, which "
                          "found its tables (docs/policy-search.md)."),
        click.option("--out", "out", metavar="PREFIX", help="Write PREFIX.toml (the policy) and, for MGMC, .csv and .png."),
        click.option("--verify", type=click.Choice(["plant"]), default=None,
                     help="plant: roll the best candidates on the MuJoCo plant and return the best one that comes "
                          "to rest where its quasi-static landing says (docs/policy-search.md)."),
        click.option("--friction", type=float, default=0.8, show_default=True, help="With --verify: the floor's friction."),
        click.option("--ramp-s", type=float, default=5.0, show_default=True,
                     help="With --verify: seconds the actuation ramps from the neutral to the policy."),
        click.option("--verify-candidates", type=click.IntRange(min=1), default=32, show_default=True,
                     help="With --verify: roll at most this many candidates."),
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
def greedy(robot_name, step, base, axis, numbering, neutral_cm, start_geometry, mirror_pairs, rod_contact, out, verify,
           friction, ramp_s, verify_candidates, options, as_json, cold_start, max_evaluations):
    """Greedy best-first search: fully actuate one more edge (or mirror pair) per expansion.

    \b
    Examples:
      tenslab search greedy --robot six-rod --step CO --base "0 8 9" --numbering fig5
      tenslab search greedy --robot twelve-rod --step PD --base "2 4 6 8" --axis "2 8"
      tenslab search greedy --robot six-rod --step CO --base "2 7 9" --verify plant --out P

    With --verify plant the search goes on past its first answer until --verify-candidates
    actuated sets with heuristic <= 0 are found; the best of them (by heuristic) that comes
    to rest on the plant where its quasi-static landing says is the policy.
    """
    from ..policies.greedy import greedy as run

    robot, where = _setup(robot_name, step, base, axis, numbering, neutral_cm)
    _check_verify(verify, friction, ramp_s)
    result = run(robot, step, start_geometry=start_geometry, mirror_pairs=mirror_pairs, warm_start=not cold_start,
                 max_evaluations=max_evaluations, name=Path(out).name if out else None,
                 collect=verify_candidates if verify else 1, rod_contact=rod_contact, **where, options=options)
    num = numbering or robot.numbering
    checked = _verified(result, result.hits, verify, friction, ramp_s, verify_candidates,
                        f"Greedy {step} step of the {robot.name}, verified on the plant (tenslab search greedy --verify plant)",
                        "actuated", Path(out).name if out else f"greedy-{step.lower()}") if result.found else None
    units = result.space.units
    order = [" ".join(robot.edge_name(e, num) for e in units[u]) for u in result.order]
    search_info = {"kind": "greedy", "found": result.found, "evaluations": result.evaluations,
                   "evaluations_one_by_one": result.evaluations_one_by_one, "non_converged": result.non_converged,
                   "expansions": result.expansions, "order": order, "mirror_pairs": result.space.mirror_pairs,
                   "rod_contact": result.space.rod_contact,
                   "search_value_m": result.search_value, "seconds": result.seconds}
    comment = f"tenslab search greedy --step {step}{' --rod-contact' if rod_contact else ''}: {result.evaluations} evaluations " \
              f"({result.evaluations_one_by_one} one by one)"
    answer = result if checked is None else checked
    ok = result.found and (checked is None or checked.verification.chosen is not None)
    path = _write_policy(answer, out, num, comment + _verify_comment(checked)) if out and ok else None
    extra = {"evaluations": result.evaluations, "search": search_info, "output": str(path) if path else None}
    if checked is not None:
        extra["verify"] = checked.verification.summary(robot, lambda p: common.nodes_json(robot, p, num))
    out_json, rep = _report(answer, num, options, extra)
    if as_json:
        common.emit_json(out_json)
    else:
        common.echo_replay(rep, num)
        click.echo(f"greedy: {'found' if result.found else 'NOT found'} after {result.evaluations} evaluations "
                   f"({result.evaluations_one_by_one} one by one, {result.non_converged} not converged, "
                   f"{result.expansions} expansions, {result.seconds:.3f} s); actuated in order: {', '.join(order) or 'none'}")
        _echo_verify(checked, robot, num)
        if path:
            click.echo(f"wrote {path}")
    if not result.found:
        raise click.ClickException(f"no policy with heuristic <= 0 within {result.evaluations} evaluations "
                                   f"(best {result.value * 100:+.2f} cm)")
    _fail_unverified(checked)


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
@click.option("--from", "from_policy", metavar="POLICY",
              help="Search around this policy's actuation from the first generation on (e.g. one that misses on the plant).")
def mgmc(robot_name, step, base, axis, numbering, neutral_cm, start_geometry, mirror_pairs, rod_contact, out, verify,
         friction, ramp_s, verify_candidates, options, as_json, generations, samples, delta_cm, seed, progress,
         from_policy):
    """Multi-generation Monte Carlo: sample around the best actuation so far.

    Writes PREFIX.toml (the best policy), PREFIX.csv (per-generation min, mean, std of the
    heuristic) and PREFIX.png (the heuristic per generation); PREFIX defaults to
    searches/mgmc-STEP-seedSEED (the folder searches/ is created in the working folder,
    as runs/ is for `tenslab run`).

    --generations and --samples default to the paper's settings for the robot's kind
    (30 x 500 for the six-rod, 25 x 100 for the twelve-rod).

    With --verify plant the best samples of the last half of the generations are rolled on
    the plant, and the best of them (by heuristic) that comes to rest where its quasi-static
    landing says is the policy.

    \b
    Examples:
      tenslab search mgmc --robot six-rod --step CO --seed 1
      tenslab search mgmc --robot twelve-rod --step PD --generations 25 --samples 100 --delta-cm 1 --seed 1
      tenslab search mgmc --robot six-rod --step CO --base "2 7 9" --seed 1 --verify plant --out P
    """
    import sys

    from ..policies.mgmc import mgmc as run
    from ..policies.mgmc import plot_stats, write_stats_csv

    robot, where = _setup(robot_name, step, base, axis, numbering, neutral_cm)
    _check_verify(verify, friction, ramp_s)
    paper_generations, paper_samples = PAPER_MGMC[robot.edge_kind]
    generations = paper_generations if generations is None else generations
    samples = paper_samples if samples is None else samples
    start = None
    if from_policy is not None:
        start_pol = common.load_policy_arg(from_policy, robot)
        start = start_pol.d
        if where["neutral"] is None:
            where["neutral"] = start_pol.neutral_d.copy()
        start_geometry = start_geometry or start_pol.start_geometry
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
                     keep_top=4 * verify_candidates if verify else 0, start=start, rod_contact=rod_contact, **where,
                     options=options)
    style = "mirror_pairs_m" if result.space.mirror_pairs else "lengths_m"
    checked = _verified(result, result.top, verify, friction, ramp_s, verify_candidates,
                        f"MGMC {step} step of the {robot.name}: {generations} generations x {samples} samples, "
                        f"delta {delta_cm:g} cm, seed {seed}, verified on the plant (tenslab search mgmc --verify plant)",
                        style, Path(out).name, gentle=True)
    answer = result if checked is None else checked
    comment = (f"tenslab search mgmc --step {step} --generations {generations} --samples {samples} "
               f"--delta-cm {delta_cm:g} --seed {seed}" + (f" --from {from_policy}" if from_policy else "") +
               (" --rod-contact" if rod_contact else "") +
               f": heuristic {answer.value * 100:+.2f} cm") + _verify_comment(checked)
    found = checked is None or checked.verification.chosen is not None
    path = _write_policy(answer, out, num, comment) if found else None
    csv_path, png_path = Path(f"{out}.csv"), Path(f"{out}.png")
    write_stats_csv(result, csv_path)
    plot_stats(result, png_path)
    stats = [{k: (int(v[j]) if k in ("generation", "non_converged") else float(v[j])) for k, v in result.stats.items()}
             for j in range(generations)]
    search_info = {"kind": "mgmc", "generations": generations, "samples": samples, "delta_m": delta_cm / 100.0,
                   "seed": seed, "evaluations": result.evaluations, "non_converged": result.non_converged,
                   "mirror_pairs": result.space.mirror_pairs, "rod_contact": result.space.rod_contact,
                   "seconds": result.seconds, "per_generation": stats}
    extra = {"evaluations": result.evaluations, "search": search_info,
             "output": {"policy": str(path) if path else None, "csv": str(csv_path), "plot": str(png_path)}}
    if checked is not None:
        extra["verify"] = checked.verification.summary(robot, lambda p: common.nodes_json(robot, p, num))
    out_json, rep = _report(answer, num, options, extra)
    if as_json:
        common.emit_json(out_json)
    else:
        common.echo_replay(rep, num)
        click.echo(f"MGMC: {result.evaluations} evaluations ({result.non_converged} not converged) in "
                   f"{result.seconds:.2f} s; wrote {', '.join(str(p) for p in (path, csv_path, png_path) if p)}")
        _echo_verify(checked, robot, num)
    _fail_unverified(checked)


@dataclasses.dataclass
class _Checked:
    """A search's answer after the plant: the verified policy, its replay and landing."""

    policy: object
    scored: object
    landing: object
    verification: object

    @property
    def value(self) -> float:
        return float(self.scored.value[0])


def _check_verify(verify, friction, ramp_s):
    from ..physics.rolling import check_roll_inputs
    if verify:
        check_roll_inputs(friction, ramp_s, 0.0)


def _verified(result, candidates, verify, friction, ramp_s, count, description, style, name, gentle=False):
    """The search's candidates rolled on the plant (tenslab.physics.verify), or None without --verify.
    gentle: also its answer part of the way from the neutral (not for greedy: its units are all or nothing)."""
    if not verify:
        return None
    from ..physics.verify import gentler, verify_on_plant
    ds = np.concatenate([result.policy.d[None], candidates]) if candidates is not None and len(candidates) \
        else result.policy.d[None]
    v = verify_on_plant(result.space, ds, result.value, friction=friction, ramp_s=ramp_s, count=count,
                        extra=gentler(result.space, result.policy.d) if gentle else None)
    if v.chosen is None:
        return _Checked(result.policy, result.scored, result.landing, v)
    policy, scored, landing = result.space.policy(v.chosen.d, name, style, description)
    return _Checked(policy, scored, landing, v)


def _verify_comment(checked) -> str:
    if checked is None or checked.verification.chosen is None:
        return ""
    v = checked.verification
    r = v.confirm
    return (f"; verified on the MuJoCo plant (friction {v.friction:g}, ramp {v.ramp_s:g} s): candidate "
            f"{v.chosen.rank + 1} of {len(v.rolled)} rolled comes to rest on its landing, tips at {r.tip_s} s; gives up "
            f"{round(v.gives_up_m * 100, 2) + 0.0:+.2f} cm of heuristic")


def _echo_verify(checked, robot, num):
    if checked is None:
        return
    v = checked.verification
    lab = lambda p: common.nodes_json(robot, p, num)  # noqa: E731
    landed = sum(bool(c.lands) for c in v.rolled)
    click.echo(f"verified on the plant (friction {v.friction:g}, ramp {v.ramp_s:g} s): {len(v.rolled)} of "
               f"{v.eligible} eligible candidates rolled in {v.rounds} round(s), {landed} came to rest on their "
               f"landing ({v.roll_seconds:.1f} s)")
    if v.chosen is None:
        return
    r = v.confirm
    click.echo(f"  chosen: candidate {v.chosen.rank + 1} (heuristic {v.chosen.value * 100:+.2f} cm, the search's best "
               f"{v.unverified_value * 100:+.2f} cm: gives up {round(v.gives_up_m * 100, 2) + 0.0:+.2f} cm); on the plant "
               f"{' -> '.join(str(lab(b)) for b in r.bases)}, at rest on {lab(r.rest_base)}, tips at {r.tip_s} s")


def _fail_unverified(checked):
    if checked is not None and checked.verification.chosen is None:
        v = checked.verification
        raise click.ClickException(f"none of the {len(v.rolled)} candidates rolled on the plant (friction "
                                   f"{v.friction:g}, ramp {v.ramp_s:g} s) comes to rest where its quasi-static "
                                   "landing says; no policy written (try more --verify-candidates or samples)")
