"""`tenslab calibrate`: bench spring fits, the in-robot schedule and fit, calibration files."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..errors import TenslabError
from . import common
from . import main

OUT_HELP = "Calibration file to write (TOML; written atomically, only if the fit succeeds)."
# The fit differentiates equilibria exactly: it wants them precise (docs/calibration.md).
ACCURACY = common.accuracy_options_with("precise")
GAINS = click.option("--gains/--no-gains", default=None,
                     help="Fit an actuator gain per edge (default: on spool robots, whose spool radius is uncertain).")


@main.group(invoke_without_command=True)
@click.option("--port", metavar="URL", help="Robot (or simulated robot) serial URL: run the in-robot calibration.")
@common.robot_option(required=False)
@click.option("--out", "out_path", type=click.Path(dir_okay=False), help=OUT_HELP)
@click.option("--bench", "bench_path", type=click.Path(exists=True, dir_okay=False),
              help="Bench calibration (tenslab calibrate bench) fixing the stiffness scale and spring l0.")
@click.option("--repeats", type=int, default=8, show_default=True,
              help="Readings per pose (their mean is fitted: 1 mm sensor noise -> 0.35 mm).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the schedule's random poses.")
@click.option("--ramp-speed", type=float, default=1.0, show_default=True, help="Actuator ramp speed, cm/s.")
@click.option("--settle", type=float, default=1.0, show_default=True, help="Wait after each move, s.")
@GAINS
@ACCURACY
@click.pass_context
def calibrate(ctx, port, robot_name, out_path, bench_path, repeats, seed, ramp_speed, settle, gains, accuracy, tol,
              max_iter):
    """Calibrate springs and actuators (docs/calibration.md).

    \b
    On the robot:   tenslab calibrate --port URL --robot six-rod --out cal.toml
    From files:     tenslab calibrate bench spring.csv --out bench.toml --plot fit.png
                    tenslab calibrate fit recording.csv --robot six-rod --out cal.toml
    Inspect:        tenslab calibrate schedule --robot six-rod
                    tenslab calibrate show cal.toml
    """
    if ctx.invoked_subcommand is not None:
        return
    if not port:
        click.echo(ctx.get_help())
        raise TenslabError("give --port URL (and --robot, --out) to calibrate on the robot, or a subcommand")
    if not robot_name or not out_path:
        raise TenslabError("calibrating on the robot needs --robot and --out")
    from ..calibration.record import DriverMeasurer, record
    from ..calibration.schedule import build_schedule

    robot = common.load_robot_arg(robot_name)
    prior = _prior(robot, bench_path)
    driver, meta = _open_driver(port, robot)
    schedule = build_schedule(robot, seed=seed)
    click.echo(f"calibrating {robot.name} on {port}: {len(schedule)} poses x {repeats} readings", err=True)
    measurer = DriverMeasurer(driver, ramp_speed=ramp_speed / 100.0, settle_s=settle)
    conversions = measurer.conversions()
    if conversions:
        meta["conversions"] = json.dumps(conversions, separators=(",", ":"))
    try:
        rec = record(robot, schedule, measurer, repeats=repeats, meta=meta)
    finally:
        driver.close()
    data_path = Path(out_path).with_suffix(".data.csv")
    rec.save(data_path)  # the raw readings first: a failed fit can be redone from them
    _fit_and_write(rec, prior, out_path, data_path, as_json=False, gains=gains,
                   solver=common.solver_options(accuracy, tol, max_iter))


def _open_driver(port, robot):
    """The robot driver on `port` (nominal conversions: the fit corrects them) and its handshake facts."""
    try:
        from ..drivers import connect
    except ImportError:
        raise TenslabError("the robot drivers (tenslab.drivers) are not in this build: record a "
                           "schedule and fit it with 'tenslab calibrate fit RECORDING.csv', or try "
                           "'tenslab calibrate simulate'") from None
    driver = connect(port, robot)
    hand = driver.handshake
    meta = {"port": port, "firmware_serial": hand.serial, "firmware_version": hand.firmware,
            "robot_id": hand.serial}
    return driver, meta


def _prior(robot, bench_path):
    from ..calibration.files import bench_prior, load_calibration
    from ..calibration.fit import nominal_prior
    return nominal_prior(robot) if not bench_path else bench_prior(robot, load_calibration(bench_path))


@calibrate.command()
@click.argument("csv_path", metavar="FILE.csv", type=click.Path(dir_okay=False))
@click.option("--out", "out_path", type=click.Path(dir_okay=False), help=OUT_HELP)
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), help="PNG of the fit and its residuals.")
@click.option("--l0", "l0_cm", type=float, default=None, help="Known rest length in cm: fit k alone.")
@click.option("--spring", "spring_id", default="*", show_default=True,
              help="Spring id when the file has no spring column: '*' (every spring of the robot), 'A-B' or 'A-B/S'.")
@click.option("--spring-column", default="spring", show_default=True, help="Column grouping rows by spring.")
@common.robot_option(required=False)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the bootstrap.")
@common.json_option
def bench(csv_path, out_path, plot_path, l0_cm, spring_id, spring_column, robot_name, seed, as_json):
    """Fit F = k * max(l - l0, 0) to force-length samples of a load-cell rig.

    FILE.csv has a length and a force column with units in the header (length_mm,
    force_N, 'length [cm]', ...), optionally a spring column naming the spring of each row.
    Standard errors are a bootstrap of the robust fit (the Jacobian's are optimistic).
    """
    from ..calibration.bench import fit_bench_file, plot_fits
    from ..calibration.files import bench_document, file_sha256, save_calibration

    fits = fit_bench_file(csv_path, l0=None if l0_cm is None else l0_cm / 100.0, spring_column=spring_column,
                          spring=spring_id, seed=seed)
    robot = common.load_robot_arg(robot_name) if robot_name else None
    doc = bench_document(fits, {"data_file": str(csv_path), "data_sha256": file_sha256(csv_path)},
                         robot.name if robot else "")
    if robot is not None:  # check the spring ids name springs of the robot before writing
        from ..calibration.files import spring_targets
        for fit in fits:
            spring_targets(robot, fit.spring, csv_path)
    if plot_path:
        plot_fits(fits, plot_path)
    if out_path:
        save_calibration(doc, out_path)
    if as_json:
        common.emit_json({"springs": [fit.summary() for fit in fits], "out": out_path, "plot": plot_path})
        return
    for fit in fits:
        fixed = " (given)" if fit.l0_fixed else f" ± {fit.l0_se * 1e3:.2f}"
        click.echo(f"spring {fit.spring}: k = {fit.k:.1f} ± {fit.k_se:.1f} N/m, l0 = {fit.l0 * 1e3:.2f}{fixed} mm; "
                   f"{fit.n_points} samples ({fit.n_taut} taut, {fit.n_slack} slack, {fit.n_outliers} outliers), "
                   f"residual rms {fit.residual_rms:.3g} N, robust sigma {fit.residual_sigma:.3g} N")
    click.echo(f"standard errors: {fits[0].se_method}; the Jacobian's (optimistic with a robust loss): "
               + ", ".join(f"k ± {f.k_se_jacobian:.1f} N/m, l0 ± {f.l0_se_jacobian * 1e3:.2f} mm" for f in fits))
    for path, what in ((out_path, "calibration"), (plot_path, "plot")):
        if path:
            click.echo(f"wrote {what} {path}")


@calibrate.command()
@common.robot_option()
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--random", "n_random", type=int, default=None, help="Random fit poses (default: one per edge).")
@click.option("--margin", "margin_cm", type=float, default=0.5, show_default=True, help="Distance kept from d_min/d_max, cm.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), help="CSV of the poses (one row per pose, d in m).")
def schedule(robot_name, seed, n_random, margin_cm, out_path):
    """Print (or write) the calibration schedule: every pose, in order."""
    import pandas as pd
    from ..fileio import write_atomic
    from ..calibration.schedule import build_schedule

    robot = common.load_robot_arg(robot_name)
    sched = build_schedule(robot, margin=margin_cm / 100.0, n_random=n_random, seed=seed)
    frame = pd.DataFrame(sched.d, columns=[f"{n}_m" for n in robot.edge_names()])
    frame.insert(0, "label", sched.labels)
    frame.insert(0, "set", sched.sets)
    if out_path:
        write_atomic(out_path, frame.to_csv(index_label="pose", float_format="%.6g"))
        click.echo(f"wrote {len(sched)} poses to {out_path}")
        return
    click.echo(f"{robot.name}: {len(sched)} poses ({sched.sets.count('fit')} fit, {sched.sets.count('holdout')} "
               f"held out), every d within [d_min + {margin_cm:g}, d_max - {margin_cm:g}] cm")
    for i, (which, label, d) in enumerate(zip(sched.sets, sched.labels, sched.d)):
        click.echo(f"{i:4d} {which:8s} {label:28s} d = {d.min() * 100:5.2f}..{d.max() * 100:5.2f} cm")


@calibrate.command()
@click.argument("data_path", metavar="RECORDING.csv", type=click.Path(dir_okay=False))
@common.robot_option()
@click.option("--out", "out_path", type=click.Path(dir_okay=False), help=OUT_HELP)
@click.option("--bench", "bench_path", type=click.Path(exists=True, dir_okay=False),
              help="Bench calibration fixing the stiffness scale and separating zero offsets from l0.")
@GAINS
@ACCURACY
@common.json_option
def fit(data_path, robot_name, out_path, bench_path, gains, accuracy, tol, max_iter, as_json):
    """Fit a recorded in-robot schedule (docs/calibration.md): rest lengths, relative stiffness,
    what the data cannot identify, and the error before and after."""
    from ..calibration.record import load_recording

    robot = common.load_robot_arg(robot_name)
    rec = load_recording(data_path, robot)
    _fit_and_write(rec, _prior(robot, bench_path), out_path, data_path, as_json, gains,
                   common.solver_options(accuracy, tol, max_iter))


def _fit_and_write(rec, prior, out_path, data_path, as_json, gains=None, solver=None):
    from ..calibration.files import in_robot_document, save_calibration
    from ..calibration.fit import fit_recording

    result = fit_recording(rec, prior, gains=gains, solver=solver)
    doc = in_robot_document(result, {**rec.meta, "data_file": str(data_path), "data_sha256": rec.sha256})
    if out_path:
        save_calibration(doc, out_path)
    if as_json:
        common.emit_json({"out": out_path, **doc})
        return
    _print_fit(result, doc)
    if out_path:
        click.echo(f"wrote calibration {out_path}")


def _print_fit(result, doc):
    robot = result.robot
    click.echo(f"{robot.name}: {result.n_poses['fit']} fit poses, {result.n_poses['holdout']} held out, "
               f"{result.n_readings} readings each; length noise {result.data_fit.length_sigma * 1e3:.2f} mm "
               f"({result.data_fit.sigma_source}); chi2/dof {result.ident.chi2_per_dof:.2f}")
    gains = bool(result.ident.identified["gain"].any())
    click.echo(f"{'edge':>7s} {'rest mm':>9s} {'± mm':>6s} {'offset mm':>9s} {'k_eff N/m':>10s} {'± N/m':>7s} "
               f"{'k':>8s}" + ("   gain %   ± %" if gains else ""))

    def value(entry, key, scale, width, digits):
        return f"{entry[key] * scale:{width}.{digits}f}" if key in entry else f"{'-':>{width}s}"

    for name in robot.edge_names():
        entry = doc["edges"][name]
        line = (f"{name:>7s} {entry['rest_m'] * 1e3:9.2f} {value(entry, 'rest_se_m', 1e3, 6, 2)} "
                f"{entry['zero_offset_m'] * 1e3:+9.2f} {entry['k_eff_N_per_m']:10.1f} "
                f"{value(entry, 'k_eff_se_N_per_m', 1, 7, 1)} {entry['k_identified']:>8s}")
        if gains:
            line += f" {entry['gain'] * 100:+8.2f} {value(entry, 'gain_se', 100, 5, 2)}"
        click.echo(line)
    if not result.rms:
        click.echo("no length readings (no edge-length sensors): no predicted - measured length error to report")
    for which, row in result.rms.items():
        ratio = row["nominal"] / row["calibrated"] if row["calibrated"] > 0 else float("inf")
        click.echo(f"rms predicted - measured, {which} poses: nominal {row['nominal'] * 1e3:.2f} mm -> "
                   f"calibrated {row['calibrated'] * 1e3:.2f} mm ({ratio:.1f}x)")
    click.echo(f"stiffness scale from: {result.scale_from}")
    if not result.not_identified:
        click.echo("not identified: nothing (the data pin every fitted parameter)")
        return
    click.echo("not identified (kept at the prior, not guessed):")
    for text in result.not_identified:
        click.echo(f"  - {text}")


@calibrate.command()
@common.robot_option()
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="Recording CSV to write.")
@click.option("--seed", type=int, default=1, show_default=True, help="Seed of the hidden parameters and noise.")
@click.option("--repeats", type=int, default=8, show_default=True,
              help="Readings per pose (their mean is fitted: 1 mm sensor noise -> 0.35 mm).")
@click.option("--noise", "noise_mm", type=float, default=1.0, show_default=True, help="Length noise per reading, mm.")
@click.option("--tensions", is_flag=True, help="Also record spool tensions (as from motor current).")
def simulate(robot_name, out_path, seed, repeats, noise_mm, tensions):
    """Record the schedule on a solver-simulated robot with hidden spring parameters (no hardware)."""
    from ..calibration.record import record
    from ..calibration.schedule import build_schedule
    from ..calibration.synthetic import SolverMeasurer, hidden_parameters

    robot = common.load_robot_arg(robot_name)
    truth = hidden_parameters(robot, seed)
    measurer = SolverMeasurer(robot, truth, seed=seed, length_noise=noise_mm / 1000.0, tensions=tensions)
    rec = record(robot, build_schedule(robot), measurer, repeats=repeats,
                 meta={"source": f"solver with hidden parameters, seed {seed}"})
    rec.save(out_path)
    click.echo(f"wrote {out_path}: {len(rec.d)} poses x {repeats} readings (sha256 {rec.sha256[:12]})")


@calibrate.command()
@click.argument("cal_path", metavar="CAL.toml", type=click.Path(dir_okay=False))
@common.json_option
def show(cal_path, as_json):
    """Print a calibration file's header, fit statistics and what it could not identify."""
    from ..calibration.files import load_calibration

    cal = load_calibration(cal_path)
    if as_json:
        common.emit_json({"sha256": cal.sha256, **cal.doc})
        return
    head = cal.header
    click.echo(f"{cal_path}: {head['kind']} calibration of {head.get('robot') or 'any robot'}, {head['date']}, "
               f"tenslab {head['tenslab_version']}, sha256 {cal.sha256[:12]}")
    for key, value in cal.doc.get("fit", {}).items():
        if isinstance(value, list):
            click.echo(f"  {key}:")
            for item in value:
                click.echo(f"    - {item}")
        else:
            click.echo(f"  {key} = {value}")
    section = "springs" if cal.kind == "bench" else "edges"
    click.echo(f"  {len(cal.doc[section])} {section}")
