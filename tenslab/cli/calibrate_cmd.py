"""`tenslab calibrate`: bench spring fits, the in-robot schedule and fit, calibration files."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import TenslabError
from . import common

OUT_HELP = "Calibration file to write (TOML; written atomically, only if the fit succeeds)."
# The fit differentiates equilibria exactly: it wants them precise (docs/calibration.md).
ACCURACY = common.accuracy_options_with("precise")
SCENE = click.option("--scene", default="auto", show_default=True, metavar="auto|free|standing",
                     help="The fit's model of the robot: free-floating (hung up: docs/paper.md's form-finding) or "
                          "standing on the floor under its weight, each pose on the base its ground contacts "
                          "(STAT gnd=) reported. auto: standing when the robot reports ground contacts, else free.")
GAINS = click.option("--gains/--no-gains", default=None,
                     help="Fit an actuator gain per edge (default: on spool robots, whose spool radius is uncertain).")


@click.group(invoke_without_command=True)
@click.option("--port", metavar="URL", help="Robot (or simulated robot) serial URL: run the in-robot calibration.")
@common.robot_option(required=False)
@click.option("--out", "out_path", type=click.Path(dir_okay=False), help=OUT_HELP)
@click.option("--resume", "resume_spec", metavar="SESSION",
              help="Go on with an interrupted calibration session (its folder, or its id in --dir): read the "
                   "poses its journal lacks, then fit. --port, --out and --bench may change; the schedule not.")
@click.option("--dir", "cal_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of calibration sessions (default: ./calibrations, or $TENSLAB_CALIBRATIONS).")
@click.option("--bench", "bench_path", type=click.Path(exists=True, dir_okay=False),
              help="Bench calibration (tenslab calibrate bench) fixing the stiffness scale and spring l0.")
@click.option("--repeats", type=int, callback=common.in_range, default=8, show_default=True,
              help="Readings per pose (their mean is fitted: 1 mm sensor noise -> 0.35 mm).")
@click.option("--seed", type=int, callback=common.in_range, default=0, show_default=True, help="Seed of the schedule's random poses.")
@click.option("--random", "n_random", type=int, callback=common.in_range, default=None,
              help="Random fit poses (default: one per edge); fewer make a shorter, less informative session.")
@click.option("--holdout-random", "n_holdout", type=int, callback=common.in_range, default=8, show_default=True,
              help="Random held-out poses (besides the shipped policies).")
@click.option("--ramp-speed", type=float, callback=common.in_range, default=1.0, show_default=True, help="Actuator ramp speed, cm/s.")
@click.option("--settle", type=float, callback=common.in_range, default=1.0, show_default=True, help="Wait after each move, s.")
@common.calibration_serial_option
@GAINS
@SCENE
@ACCURACY
@click.pass_context
def calibrate(ctx, port, robot_name, out_path, resume_spec, cal_dir, bench_path, repeats, seed, n_random, n_holdout,
              ramp_speed, settle, calibration_serial, gains, scene, options):
    """Calibrate springs and actuators (docs/calibration.md).

    \b
    On the robot:   tenslab calibrate --port URL --robot six-rod --out cal.toml
                    (a session folder in ./calibrations journals every pose as it is read;
                    after Ctrl-C or a crash: tenslab calibrate --resume SESSION)
    From files:     tenslab calibrate bench spring.csv --out bench.toml --plot fit.png
                    tenslab calibrate fit recording.csv --robot six-rod --out cal.toml
    Inspect:        tenslab calibrate schedule --robot six-rod
                    tenslab calibrate show cal.toml
    """
    if ctx.invoked_subcommand is not None:
        return
    from ..runner import calibration as session
    check_scene(scene)

    directory = session.default_dir() if cal_dir is None else Path(cal_dir)
    if resume_spec:
        if robot_name:
            raise click.UsageError("--resume takes no --robot: the session says which robot it calibrates")
        folder = session.open_folder(resume_spec, directory)
        m = folder.manifest
        if m.get("status") == session.COMPLETED:
            raise TenslabError(f"calibration {folder.path.name} is already completed (it wrote {m.get('out')}); "
                               f"nothing to resume, the robot was not touched")
        folder.acquire()
        robot = common.load_robot_arg(m["robot"]["source"] or m["robot"]["name"])
        settings = {**m["settings"], "out": out_path or m["out"], "bench": bench_path or m.get("bench"),
                    "port": port or m["port"]}
        gains = settings.get("gains") if gains is None else gains
        settings["scene"] = scene if ctx.get_parameter_source("scene").name != "DEFAULT" else settings.get("scene", scene)
        _session(folder, robot, session.load_schedule(folder, robot), settings, gains, options, resumed=True)
        return
    if not port:
        click.echo(ctx.get_help())
        raise TenslabError("give --port URL (and --robot, --out) to calibrate on the robot, or a subcommand")
    if not robot_name or not out_path:
        raise TenslabError("calibrating on the robot needs --robot and --out")
    from ..calibration.schedule import build_schedule

    robot = common.load_robot_arg(robot_name)
    _prior(robot, bench_path)  # a bad bench file is refused before the robot moves
    schedule = build_schedule(robot, seed=seed, n_random=n_random, n_holdout_random=n_holdout)
    settings = {"repeats": repeats, "ramp_speed_m_per_s": ramp_speed / 100.0, "settle_s": settle, "gains": gains,
                "scene": scene}
    driver, hand = _open_driver(port, robot)
    try:
        if bench_path:  # a bench calibration that names a robot is that robot's
            from ..calibration.files import load_calibration
            common.check_calibration_serial(load_calibration(bench_path), hand["serial"], calibration_serial)
        folder = session.create(robot, schedule, {"port": port, "out": str(Path(out_path).resolve()),
                                                  "bench": str(Path(bench_path).resolve()) if bench_path else None,
                                                  "settings": settings, "firmware": hand}, directory)
    except BaseException:
        driver.close()
        raise
    _session(folder, robot, schedule, {**settings, "out": out_path, "bench": bench_path, "port": port},
             gains, options, resumed=False, driver=driver)


def _session(folder, robot, schedule, settings, gains, options, resumed, driver=None):
    """Read the poses the session's journal lacks (progress on stderr), then fit, on the session
    engine a run uses (runner/lifecycle.py): every way out leaves the folder saying how it
    ended and a robot that moved stopped, its stop journalled as the session's own when it is
    (the resume clears that one, and only a person clears another's)."""
    from ..calibration.record import DriverMeasurer
    from ..runner import calibration as session
    from ..runner.lifecycle import Lifecycle
    from ..runner.records import Kind
    from ..runner.robot import DriverRobot

    port, total = settings["port"], len(schedule)
    done = len(session.poses_done(folder))
    held = {"driver": driver}

    def body(life):
        if done < total:
            if held["driver"] is None:
                held["driver"], hand = _open_driver(port, robot)
                session.check_robot(folder, robot, hand)
            driver = held["driver"]
            folder.append(Kind.SESSION_START, port=port, resumed=resumed, done=done,
                          firmware=driver.handshake.as_dict())
            # the run's robot: latches found on a resume cleared only when they are this session's own
            stoppable = DriverRobot(driver, what="calibration session")
            stoppable.prepare(resumed, folder.records(), folder.append)
            measurer = DriverMeasurer(driver, ramp_speed=settings["ramp_speed_m_per_s"], settle_s=settings["settle_s"])
            _check_conversions(folder, measurer.conversions())
            life.arm(stoppable)
            click.echo(f"calibrating {robot.name} on {port}: {total} poses x {settings['repeats']} readings"
                       + (f", {done} already read" if done else "") + f"; session {folder.path}", err=True)
            session.record_poses(folder, schedule, measurer, settings["repeats"],
                                 on_pose=PoseProgress(schedule, done))
        _close(held)  # the robot is let go before the fit (minutes on a slow machine)
        life.disarm()
        _fit_session(folder, robot, schedule, settings, gains, options)

    def finish(life, status, reason):
        folder.finish(status, reason, poses_done=_n_done(folder))
        _close(held)
        return status, reason

    life = Lifecycle(folder, Kind.SESSION_END, port=port, resumed=resumed, done=done, what="calibration",
                     interrupted=lambda signal_name: f"{signal_name} after {_n_done(folder)} of {total} poses",
                     port_errors=True)
    status, reason = life.live(body, finish)
    if status != session.COMPLETED:
        _conclude(folder, status, reason, life.stop.state, port)


def _close(held) -> None:
    if held["driver"] is not None:
        try:
            held["driver"].close()
        except Exception:  # noqa: BLE001 (a dead link may not close cleanly; the session is over)
            pass
        held["driver"] = None


def _n_done(folder) -> int:
    from ..runner.calibration import poses_done
    return len(poses_done(folder))


def _conclude(folder, status, reason, stopped, port):
    from ..runner.store import INTERRUPTED
    m = folder.manifest
    click.echo(f"calibration {status}: {reason}", err=True)
    click.echo(f"{m['poses_done']} of {m['poses_total']} poses kept in {folder.path}", err=True)
    if stopped:  # a robot that could not be stopped is said in red: a person must act
        click.secho(f"the robot: {stopped}", err=True, fg="red" if stopped.startswith("NOT") else None)
    # the session's own stop is cleared by its resume; another's (or a stop not known as ours) by a person
    person = stopped is not None and stopped.startswith("emergency stop latched") and "--resume clears it" not in stopped
    clear = f"tenslab estop --port {port} --clear, then " if person else ""
    click.echo(f"go on with: {clear}tenslab calibrate --resume {folder.path}", err=True)
    raise SystemExit(130 if status == INTERRUPTED else 1)


def _check_conversions(folder, conversions):
    """The driver's conversions are the recording's header: they must not change within a session."""
    known = folder.manifest.get("conversions")
    if known is None:
        folder.write_manifest(conversions=conversions)
    elif conversions != known:
        raise TenslabError(f"calibration {folder.path.name}: the driver's conversions differ from those the "
                           f"session started with; its readings would not be one recording")


def _fit_session(folder, robot, schedule, settings, gains, options):
    """The journal's readings -> recording.csv in the folder and OUT.data.csv beside OUT, then the fit."""
    from ..fileio import write_atomic
    from ..runner import calibration as session
    from ..runner.records import Kind
    rec = session.recording(folder, robot, schedule, session.handshake_meta(folder))
    out = Path(settings["out"])
    data_path = out.with_suffix(".data.csv")
    rec.save(data_path)  # the raw readings first: a failed fit can be redone from them
    write_atomic(folder.path / session.RECORDING, rec.to_csv_text())
    result = _fit_and_write(rec, _prior(robot, settings.get("bench")), out, data_path, as_json=False, gains=gains,
                            options=options, scene=settings.get("scene"))
    folder.append(Kind.FIT, out=str(out), data_file=str(data_path), data_sha256=rec.sha256,
                  scene=result.stance.name)
    # where a later --resume or a person finds it, and the scene the fit used (auto resolved)
    folder.write_manifest(out=str(out.resolve()), scene=result.stance.name)


class PoseProgress:
    """Progress of a session on stderr: the pose, the time spent and the time left, estimated from
    this attempt's poses so far (redrawn in place on a terminal, a line a pose elsewhere)."""

    def __init__(self, schedule, done: int, stream=None):
        import sys
        import time
        self.schedule, self.first_done = schedule, done
        self.stream = stream or sys.stderr
        self.live = self.stream.isatty()
        self.t0 = time.monotonic()

    def __call__(self, pose: int, n_done: int, seconds: float) -> None:
        import time
        total = len(self.schedule)
        elapsed = time.monotonic() - self.t0
        left = elapsed / (n_done - self.first_done) * (total - n_done)
        text = (f"pose {n_done}/{total} ({self.schedule.labels[pose]}, {seconds:.1f} s): {duration(elapsed)} so far, "
                + (f"about {duration(left)} left" if n_done < total else "all read; fitting"))
        if self.live:
            self.stream.write("\r\033[K" + text + ("\n" if n_done == total else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def duration(seconds: float) -> str:
    """12 s, 4 min 05 s, 1 h 02 min: as a person reads a time left."""
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def _open_driver(port, robot):
    """The robot driver on `port` (nominal conversions: the fit corrects them) and its handshake."""
    from ..drivers import connect
    driver = connect(port, robot)
    return driver, driver.handshake.as_dict()


def _prior(robot, bench_path):
    from ..model import Model
    return Model.load(robot, calibration=bench_path or None).prior()


@calibrate.command()
@click.argument("csv_path", metavar="FILE.csv", type=click.Path(dir_okay=False))
@click.option("--out", "out_path", type=click.Path(dir_okay=False), help=OUT_HELP)
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), help="PNG of the fit and its residuals.")
@click.option("--l0", "l0_cm", type=float, callback=common.in_range, default=None, help="Known rest length in cm: fit k alone.")
@click.option("--spring", "spring_id", default="*", show_default=True,
              help="Spring id when the file has no spring column: '*' (every spring of the robot), 'A-B' or 'A-B/S'.")
@click.option("--spring-column", default="spring", show_default=True, help="Column grouping rows by spring.")
@common.robot_option(required=False)
@click.option("--seed", type=int, callback=common.in_range, default=0, show_default=True, help="Seed of the bootstrap.")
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
@click.option("--seed", type=int, callback=common.in_range, default=0, show_default=True)
@click.option("--random", "n_random", type=int, callback=common.in_range, default=None, help="Random fit poses (default: one per edge).")
@click.option("--margin", "margin_cm", type=float, callback=common.in_range, default=0.5, show_default=True,
              help="Distance kept from d_min/d_max, cm.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), help="CSV of the poses (one row per pose, d in m).")
def schedule(robot_name, seed, n_random, margin_cm, out_path):
    """Print (or write) the calibration schedule: every pose, in order."""
    from ..calibration.schedule import build_schedule
    from ..fileio import write_atomic

    robot = common.load_robot_arg(robot_name)
    sched = build_schedule(robot, margin=margin_cm / 100.0, n_random=n_random, seed=seed)
    if out_path:
        write_atomic(out_path, sched.to_csv_text(robot))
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
@SCENE
@ACCURACY
@common.json_option
def fit(data_path, robot_name, out_path, bench_path, gains, scene, options, as_json):
    """Fit a recorded in-robot schedule (docs/calibration.md): rest lengths, relative stiffness,
    what the data cannot identify, and the error before and after."""
    from ..calibration.record import load_recording

    check_scene(scene)
    robot = common.load_robot_arg(robot_name)
    rec = load_recording(data_path, robot)
    _fit_and_write(rec, _prior(robot, bench_path), out_path, data_path, as_json, gains,
                   options, scene)


def check_scene(scene):
    """--scene: one of auto, free, standing (before any robot moves or file is read)."""
    from ..calibration.fit import InRobotFitError
    from ..calibration.fit import check_scene as check
    try:
        check(scene)
    except InRobotFitError as exc:  # the library names the option, the CLI its flag
        raise TenslabError(f"--{exc}") from None


def _fit_and_write(rec, prior, out_path, data_path, as_json, gains=None, options=None, scene=None):
    from ..calibration.files import in_robot_document, save_calibration
    from ..calibration.fit import fit_recording

    result = fit_recording(rec, prior, gains=gains, options=options, scene=scene)
    doc = in_robot_document(result, {**rec.meta, "data_file": str(data_path), "data_sha256": rec.sha256})
    if out_path:
        save_calibration(doc, out_path)
    if as_json:
        common.emit_json({"out": out_path, **doc})
        return result
    _print_fit(result, doc)
    if out_path:
        click.echo(f"wrote calibration {out_path}")
    return result


def _print_fit(result, doc):
    robot = result.robot
    click.echo(f"{robot.name}: {result.n_poses['fit']} fit poses, {result.n_poses['holdout']} held out, "
               f"{result.n_readings} readings each; length noise {result.data_fit.length_sigma * 1e3:.2f} mm "
               f"({result.data_fit.sigma_source}); chi2/dof {result.ident.chi2_per_dof:.2f}"
               + ("; standing on the floor (each pose on the base its ground contacts reported)"
                  if result.stance.standing else ""))
    gains = bool(result.ident.identified["gain"].any())
    # the zero offset is told apart from the springs' l0 only with a bench l0 (zero_offset_separated):
    # without one the fit knows only their sum, the rest length, and the column would show a guess
    offsets = any(doc["edges"][name].get("zero_offset_separated") for name in robot.edge_names())
    click.echo(f"{'edge':>7s} {'rest mm':>9s} {'± mm':>6s}" + (f" {'offset mm':>9s}" if offsets else "")
               + f" {'k_eff N/m':>10s} {'± N/m':>7s} {'k':>8s}" + ("   gain %   ± %" if gains else ""))

    def value(entry, key, scale, width, digits):
        return f"{entry[key] * scale:{width}.{digits}f}" if key in entry else f"{'-':>{width}s}"

    for name in robot.edge_names():
        entry = doc["edges"][name]
        offset = (f" {entry['zero_offset_m'] * 1e3:+9.2f}" if entry.get("zero_offset_separated") else f" {'-':>9s}") \
            if offsets else ""
        line = (f"{name:>7s} {entry['rest_m'] * 1e3:9.2f} {value(entry, 'rest_se_m', 1e3, 6, 2)}{offset} "
                f"{entry['k_eff_N_per_m']:10.1f} {value(entry, 'k_eff_se_N_per_m', 1, 7, 1)} {entry['k_identified']:>8s}")
        if gains:
            line += f" {entry['gain'] * 100:+8.2f} {value(entry, 'gain_se', 100, 5, 2)}"
        click.echo(line)
    if not result.rms:
        click.echo("no length readings (no edge-length sensors): no predicted - measured length error to report")
    for which, row in result.rms.items():
        ratio = row["nominal"] / row["calibrated"] if row["calibrated"] > 0 else float("inf")
        click.echo(f"rms predicted - measured, {which} poses: nominal {row['nominal'] * 1e3:.2f} mm -> "
                   f"calibrated {row['calibrated'] * 1e3:.2f} mm ({ratio:.1f}x)")
    for text in result.left_out:
        click.echo(f"left out: {text}")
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
@click.option("--seed", type=int, callback=common.in_range, default=1, show_default=True, help="Seed of the hidden parameters and noise.")
@click.option("--repeats", type=int, callback=common.in_range, default=8, show_default=True,
              help="Readings per pose (their mean is fitted: 1 mm sensor noise -> 0.35 mm).")
@click.option("--noise", "noise_mm", type=float, callback=common.in_range, default=1.0, show_default=True,
              help="Length noise per reading, mm.")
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
