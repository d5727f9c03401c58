"""Issue 18 items 5, 9-11: bad input is refused in one line naming the value (and what is
allowed), before anything is sent to a robot; nothing is accepted silently.

Every test goes through the CLI (click's CliRunner) or the loaders a command calls, against
the simulated robot over real pyserial."""

import pytest
from _drivers_support import fresh_sims, sim_url  # noqa: F401 (fixture)
from click.testing import CliRunner

import tenslab.sim
from tenslab.cli import main

pytestmark = pytest.mark.usefixtures("fresh_sims")
LONG = "x" * 5000  # "File name too long" for the OS


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def one_line_error(result, *words):
    """The command failed with exactly one line, `Error: ...`, holding every word."""
    lines = result.output.strip().splitlines()
    assert result.exit_code == 1, result.output
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


# -- item 9: one-line errors naming the value ------------------------------------------------------
@pytest.mark.parametrize("speed, shown", [("0", "0.0"), ("1e-9", "1e-09"), ("-3", "-3.0"), ("inf", "inf")])
def test_move_ramp_speed_out_of_range_is_refused_before_connecting(speed, shown):
    url = sim_url()
    line = one_line_error(run("move", "--port", url, "--ramp-speed", speed, "1-5=25"),
                          f"--ramp-speed {shown} is outside the physical range 0.01 .. 100 cm/s")
    assert "connecting" not in line
    assert url not in tenslab.sim.registry._SIMS  # the port was never opened: no robot was made


@pytest.mark.parametrize("url, words", [
    ("socket://127.0.0.1:99999", ("'99999' is not a TCP port (0 .. 65535)",)),
    ("sim://six-rod?seed=-1", ("sim option seed=-1 is outside the physical range 0 .. 4294967295",)),
    ("sim://six-rod?timescale=1e-6", ("sim option timescale=1e-06 is outside the physical range 0.01 .. 1000",)),
    ("sim://six-rod?speed=1e-300", ("sim option speed=1e-300 is outside the physical range 0.0001 .. 1 m/s",)),
])
def test_a_port_url_out_of_range_is_one_line(url, words):
    one_line_error(run("probe", "--port", url), *words)


@pytest.mark.parametrize("args", [("relax", "--robot", LONG), ("run", LONG, "--dry-run"),
                                  ("policy", "show", LONG)])
def test_a_name_thousands_of_characters_long_is_unknown_in_one_line(args):
    line = one_line_error(run(*args), "unknown", "x" * 50 + "...", "and no such file")
    assert len(line) < 400  # the name is cut, not printed whole


@pytest.mark.parametrize("args, words", [(("report", LONG), "not a run folder"),
                                         (("run", "--resume", LONG), "not a run folder"),
                                         (("calibrate", "--resume", LONG), "not a calibration session")])
def test_a_run_or_session_name_thousands_of_characters_long_is_one_line(args, words, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # (runs/ and calibrations/ of this test alone)
    line = one_line_error(run(*args), words, "x" * 50 + "...")
    assert len(line) < 400


def test_a_latched_robot_is_refused_before_move_says_it_is_moving():
    url = sim_url(speed=0.5)
    assert run("estop", "--port", url).exit_code == 0
    result = run("move", "--port", url, "1-5=25")
    assert result.exit_code == 1
    assert "moving" not in result.output
    assert f"Error: the robot on {url} is latched (ESTOP" in result.output and "nothing was moved" in result.output
    assert f"tenslab estop --port {url} --clear" in result.output  # a person's decision, said how
    assert tenslab.sim.attach(url).firmware.stats.motion_commands == 0


def robot_file(tmp_path, old, new):
    """The shipped six-rod's file with one change, as a lab's own robot file."""
    from tenslab.robots import DATA
    text = (DATA / "six-rod.toml").read_text()
    assert old in text
    path = tmp_path / "mine.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def test_a_spring_k_of_1e300_is_refused_not_inf_in_json(tmp_path):
    path = robot_file(tmp_path, "k_N_per_m = 1193.0", "k_N_per_m = 1e300")
    one_line_error(run("relax", "--robot", path, "--json"),
                   f"{path}: key 'spring.k_N_per_m': 1e+300 is outside the physical range 1 .. 1e+06 N/m")


def test_a_misspelt_robot_key_is_refused_by_the_experiment_files_mechanism(tmp_path):
    path = robot_file(tmp_path, "rod_length_m = 0.65", "rod_length_m = 0.65\nrod_lenght_m = 0.7")
    one_line_error(run("relax", "--robot", path), f"{path}: key 'robot.rod_lenght_m': unknown key (allowed: name, ")


def experiment(tmp_path, old, new):
    from runner_helpers import experiment_text, write_experiment
    text = experiment_text("sim://six-rod")
    assert old in text
    return write_experiment(tmp_path, text.replace(old, new, 1))


@pytest.mark.parametrize("old, new, words", [
    ('policy = "table2-mgmc-co"', 'policy = "table2-mgmc-co"\nrepeat = 1000000000',
     "key 'steps[0].repeat': 1000000000 is outside the physical range 1 .. 1000"),
    ("ramp_speed_m_per_s = 0.2", "ramp_speed_m_per_s = 1e-300",
     "key 'motion.ramp_speed_m_per_s': 1e-300 is outside the physical range 0.0001 .. 1 m/s"),
    ("timeout_s = 5.0", "timeout_s = 1e12", "key 'settle.timeout_s': 1000000000000.0 is outside the physical range 0.01 .. 3600 s"),
])
def test_an_experiment_number_out_of_range_is_one_line_before_anything_is_planned(tmp_path, old, new, words):
    path = experiment(tmp_path, old, new)
    one_line_error(run("run", path, "--dry-run"), f"{path}: {words}")


def test_an_experiment_of_too_many_steps_is_refused_before_they_are_made(tmp_path):
    steps = "\n".join('[[steps]]\npolicy = "table2-mgmc-co"\nrepeat = 1000' for _ in range(11))
    path = experiment(tmp_path, '[[steps]]\npolicy = "table2-mgmc-co"', steps)
    one_line_error(run("run", path, "--dry-run"),
                   f"{path}: key 'steps[10].repeat': the run would have 11000 steps; at most 10000 in one run")


def test_a_sweep_of_a_billion_steps_is_refused_before_it_allocates(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text('[sweep]\nrobot = "six-rod"\n[parameters]\n'
                    '"spring.k_N_per_m" = { from = 300.0, to = 3000.0, steps = 1000000000 }\n'
                    '[[tasks]]\nkind = "greedy"\nstep = "CO"\n')
    one_line_error(run("sweep", "run", path, "--out", tmp_path / "out"),
                   f"{path}: key 'parameters.\"spring.k_N_per_m\".steps': 1000000000 is outside the physical "
                   f"range 2 .. 100000")
    grid = path.read_text().replace("steps = 1000000000 }", "steps = 1000 }\n"
                                    '"spring.l0_m" = { from = 0.03, to = 0.05, steps = 1000 }')
    path.write_text(grid)
    one_line_error(run("sweep", "run", path, "--out", tmp_path / "out"),
                   f"{path}: key 'parameters': the grid has 1e+06 designs (1000 x 1000); at most 100000 in one sweep")
    assert not (tmp_path / "out").exists()


def test_a_calibration_whose_springs_entry_is_a_number_is_one_line(tmp_path):
    path = tmp_path / "bench.toml"
    path.write_text('[calibration]\nformat = "tenslab-calibration"\nformat_version = 1\nkind = "bench"\n'
                    'robot = "six-rod"\n[springs]\n"*" = 5\n')
    one_line_error(run("calibrate", "show", path),
                   f"{path}: key 'springs.*': expected a table of k_N_per_m, l0_m, got 5")


# -- item 10: refuse instead of accepting silently -------------------------------------------------
def test_a_policy_naming_one_edge_twice_under_two_spellings_is_refused(tmp_path):
    from tenslab.policies.files import DATA
    text = (DATA / "table2-mgmc-co.toml").read_text()
    assert '"1-5" = 0.291\n' in text
    path = tmp_path / "twice.toml"
    path.write_text(text.replace('"1-5" = 0.291\n', '"1-5" = 0.291\n"5-1" = 0.25\n'))
    one_line_error(run("policy", "show", path),
                   f"{path}: key 'actuation.lengths_m.5-1': edge 1-5 is already given by actuation.lengths_m.1-5 "
                   f"(one edge, two names)")
    actuated = text[:text.index("[actuation.lengths_m]")] + '[actuation]\nactuated = ["1-5", "5-1"]\n'
    path.write_text(actuated)
    one_line_error(run("policy", "show", path),
                   f"{path}: key 'actuation.actuated[1]': edge 1-5 is already given by actuation.actuated[0]")


def completed_run(tmp_path):
    """A completed one-step run of the simulated robot (folder path)."""
    from runner_helpers import experiment_text, sim_url, write_experiment
    path = write_experiment(tmp_path, experiment_text(sim_url(speed=0.5)))
    result = run("run", path, "--runs-dir", tmp_path / "runs", "-q")
    assert result.exit_code == 0, result.output
    (folder,) = (tmp_path / "runs").iterdir()
    return folder


def test_a_completed_run_whose_journal_was_torn_in_half_is_not_listed_completed(tmp_path):
    import json
    folder = completed_run(tmp_path)
    journal = folder / "journal.jsonl"
    lines = journal.read_bytes().splitlines(keepends=True)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["status"] == "completed" and manifest["last_seq"] == len(lines)
    half = b"".join(lines)[:len(b"".join(lines)) // 2]
    journal.write_bytes(half)
    kept = half.count(b"\n")
    listed = run("runs", "--runs-dir", tmp_path / "runs")
    assert listed.exit_code == 0
    (row,) = [line for line in listed.output.splitlines() if folder.name in line]
    assert "completed" not in row.split()[1] and "damaged" in row
    assert f"records {kept + 1}..{len(lines)} and 1 of the 1 steps the manifest says were done missing" in row
    one_line_error(run("report", folder), f"records {kept + 1}..{len(lines)}", "cannot be rebuilt")
    assert run("run", "--resume", folder, "--runs-dir", tmp_path / "runs").exit_code == 1  # nor resumed


# -- item 11 ---------------------------------------------------------------------------------------
def journal_of(folder):
    import json
    return [json.loads(line) for line in (folder / "journal.jsonl").read_text().splitlines(keepends=True)
            if line.endswith("\n")]


class _FillTheDisk:
    """A progress sink that fills the run's file system to the last byte at the first sample:
    the next journal write, and every one after it, finds the disk full."""

    def __init__(self, folder):
        self.filler, self.full = folder / "filler", False

    def handle(self, record):
        if record["kind"] == "sample" and not self.full:
            self.full = True
            with open(self.filler, "wb", buffering=0) as f:
                for size in (1 << 20, 1 << 12, 1):
                    try:
                        while True:
                            f.write(b"\0" * size)
                    except OSError:
                        pass


def test_a_disk_full_stop_keeps_its_reason_once_space_is_freed(tmp_path, request):
    import json

    from test_runner_safety import _ran_in_own_mount_namespace, _tmpfs
    if _ran_in_own_mount_namespace(request):  # (its mounts die with it; no root needed)
        return

    from tenslab.experiments.loader import load_experiment
    from tenslab.runner import session
    path = experiment(tmp_path, 'policy = "table2-mgmc-co"', 'policy = "table2-mgmc-co"\nrepeat = 3')
    path.write_text(path.read_text().replace("sim://six-rod", sim_url(speed=0.5)))
    with _tmpfs(tmp_path / "small", "4m") as small:
        fill = _FillTheDisk(small)
        outcome = session.start(load_experiment(path), runs_dir=small / "runs", progress=fill)
        assert fill.full and outcome.status == "failed" and outcome.reason.startswith("disk full"), outcome.reason
        folder = outcome.run.path
        end = journal_of(folder)[-1]
        assert end["kind"] == "run_end" and end["reason"].startswith("disk full: cannot write"), end  # in the space kept
        fill.filler.unlink()  # space again
        listed = run("runs", "--runs-dir", small / "runs")
        (row,) = [line for line in listed.output.splitlines() if folder.name in line]
        assert " failed " in row and "disk full: cannot write" in row, row
        manifest = json.loads((folder / "manifest.json").read_text())
        assert manifest["status"] == "failed" and manifest["reason"].startswith("disk full"), manifest
        assert not (folder / ".end-reserve.tmp").exists()


def test_a_run_whose_recording_did_not_fit_does_not_exit_0(tmp_path, request):
    from test_runner_safety import _grow, _ran_in_own_mount_namespace, _tmpfs
    if _ran_in_own_mount_namespace(request):  # (its mounts die with it; no root needed)
        return
    path = experiment(tmp_path, "sim://six-rod", sim_url(speed=0.5))
    with _tmpfs(tmp_path / "small", "1m") as small:  # the journal (50 kB) fits, the recording (2.4 MB) not
        result = run("run", path, "--runs-dir", small, "-q")
        assert result.exit_code == 1, result.output
        assert "run completed, but its folder is unfinished: disk full: cannot write" in result.output
        assert "resume it with" not in result.output  # nothing to resume: every step was done
        (folder,) = small.iterdir()
        _grow(small, "8m")
        listed = run("runs", "--runs-dir", small)
        (row,) = [line for line in listed.output.splitlines() if folder.name in line]
        assert " completed " in row and (folder / "recording.rrd").exists()  # finished from the journal


def test_a_refused_start_leaves_no_failed_run_folder(tmp_path):
    import subprocess
    import sys
    path = experiment(tmp_path, "sim://six-rod", "sim://six-rod?seed=1&speed=0.5")
    runs = tmp_path / "runs"
    bad = run("run", path, "--port", "sim://six-rod?seed=-1", "--runs-dir", runs)
    one_line_error(bad, "sim option seed=-1 is outside the physical range 0 .. 4294967295")
    held = "socket://127.0.0.1:9"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from tenslab import portowner; "
                               f"portowner.claim({held!r}, dict); print('held', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        busy = run("run", path, "--port", held, "--runs-dir", runs)
        one_line_error(busy, f"port {held} is in use by process {holder.pid}")
        assert "resume it with" not in busy.output
    finally:
        holder.kill()
        holder.wait()
    assert not runs.exists() or not any(runs.iterdir())


# -- item 5: silent mismatches ------------------------------------------------------------------------
def bench_made_on(tmp_path, serial):
    """A bench calibration (nominal springs) made on the robot of firmware serial `serial`."""
    import numpy as np

    from tenslab.calibration.bench import fit_spring
    from tenslab.calibration.files import bench_document, save_calibration
    length = np.linspace(0.03, 0.06, 40)
    doc = bench_document([fit_spring(length, 1193.0 * np.maximum(length - 0.038, 0), n_bootstrap=5)],
                         {"firmware_serial": serial}, "six-rod")
    path = tmp_path / "bench.toml"
    save_calibration(doc, path)
    return path


def test_a_calibration_made_on_another_robot_is_not_applied_silently(tmp_path):
    import json
    cal = bench_made_on(tmp_path, "SIM-six-rod-0009")
    url = sim_url(seed=1, speed=0.5)  # serial SIM-six-rod-0001
    path = experiment(tmp_path, 'robot = "six-rod"\n', f'robot = "six-rod"\ncalibration = "{cal.name}"\n')
    path.write_text(path.read_text().replace("sim://six-rod", url))
    result = run("run", path, "--runs-dir", tmp_path / "runs", "-q")
    assert result.exit_code == 1
    (line,) = [ln for ln in result.output.splitlines() if ln.startswith("run failed")]
    assert (f"{cal}: made on the robot with firmware serial 'SIM-six-rod-0009', this one's is 'SIM-six-rod-0001': "
            f"not applied; calibrate this robot, or set experiment.calibration_serial = \"SIM-six-rod-0001\" to use "
            f"it on purpose; nothing was commanded") in line
    assert tenslab.sim.attach(url).firmware.stats.motion_commands == 0
    path.write_text(path.read_text().replace('calibration = "bench.toml"\n',
                                             'calibration = "bench.toml"\ncalibration_serial = "SIM-six-rod-0001"\n'))
    on_purpose = run("run", path, "--runs-dir", tmp_path / "runs2", "-q")
    assert on_purpose.exit_code == 0, on_purpose.output
    (folder,) = (tmp_path / "runs2").iterdir()
    assert json.loads((folder / "manifest.json").read_text())["experiment"]["calibration"]["firmware_serial"] == \
        "SIM-six-rod-0009"


def test_calibrate_with_a_bench_of_another_robot_is_refused_before_a_session(tmp_path):
    cal = bench_made_on(tmp_path, "SIM-six-rod-0009")
    url = sim_url(seed=1, speed=0.5)
    result = run("calibrate", "--port", url, "--robot", "six-rod", "--out", tmp_path / "cal.toml", "--bench", cal,
                 "--dir", tmp_path / "sessions")
    one_line_error(result, "made on the robot with firmware serial 'SIM-six-rod-0009', this one's is "
                           "'SIM-six-rod-0001'", "give --calibration-serial SIM-six-rod-0001 to use it on purpose")
    assert not (tmp_path / "sessions").exists() and tenslab.sim.attach(url).firmware.stats.motion_commands == 0


def test_run_port_keeps_the_experiments_sim_options(tmp_path):
    import json
    path = experiment(tmp_path, "sim://six-rod", "sim://six-rod?seed=3&speed=0.5")
    given = sim_url()  # sim://six-rod?name=...: no seed, no speed
    result = run("run", path, "--port", given, "--runs-dir", tmp_path / "runs", "-q")
    assert result.exit_code == 0, result.output
    (folder,) = (tmp_path / "runs").iterdir()
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["firmware"]["serial"] == "SIM-six-rod-0003"  # the experiment's seed
    port = manifest["attempts"][0]["port"]
    assert "seed=3" in port and "speed=0.5" in port and given.split("?")[1] in port
    assert manifest["notes"] == []


def test_a_real_port_says_the_experiments_sim_options_do_not_apply():
    from tenslab.experiments.loader import load_experiment
    exp = load_experiment("forward-roll-dynamic", port="socket://127.0.0.1:7777")
    assert exp.port == "socket://127.0.0.1:7777"
    assert exp.notes == ("the experiment's port sim://six-rod?seed=1&speed=0.1 sets its simulated robot's options; "
                         "socket://127.0.0.1:7777 runs with its own actuators (their speed is not the simulated "
                         "0.1 m/s)",)


def test_the_dynamic_scene_report_says_when_the_robots_ramp_is_not_the_predictions(tmp_path):
    import json
    path = experiment(tmp_path, "sim://six-rod", sim_url(speed=0.02, timescale=20))  # 2 cm/s actuators
    path.write_text(path.read_text().replace("[settle]", '[scene]\nmodel = "dynamic"\nramp_s = 1.0\nsettle_s = 0.5\n'
                                                         "[settle]"))
    result = run("run", path, "--runs-dir", tmp_path / "runs", "-q")
    assert result.exit_code == 0, result.output
    (folder,) = (tmp_path / "runs").iterdir()
    (note,) = json.loads((folder / "manifest.json").read_text())["notes"]
    # table2-mgmc-co's largest change is 10 cm: 5 s at 2 cm/s, where the prediction ramps over 1 s
    assert note == ("the dynamic scene's landings are simulated with a 1 s ramp; this robot's actuators (0.02 m/s, "
                    "ramp 0.2 m/s) take up to 5.0 s (scene.ramp_s = 5.0 would match)")
    assert f"- **note**: {note}" in (folder / "report.md").read_text() and f"- **note**: {note}" in result.output


def test_move_with_a_calibration_of_another_robot_is_refused_before_moving(tmp_path):
    import dataclasses
    import json

    import numpy as np
    from test_calibration_files import fake_fit

    from tenslab.calibration.files import in_robot_document, save_calibration
    from tenslab.drivers import connect
    from tenslab.robots import load_robot
    url = sim_url(seed=1, speed=0.5)
    robot = load_robot("six-rod")
    with connect(url, robot) as driver:  # the conversions a recording on this robot would have used
        conversions = [dataclasses.asdict(e.calibration) for e in driver.edges]
    n = robot.n_edges
    doc = in_robot_document(fake_fit(robot, np.zeros(n), np.ones(n)),
                            {"firmware_serial": "SIM-six-rod-0009", "conversions": json.dumps(conversions)})
    cal = tmp_path / "cal.toml"
    save_calibration(doc, cal)
    refused = run("move", "--port", url, "--calibration", cal, "--ramp-speed", 50, "1-5=25")
    assert refused.exit_code == 1 and "moving" not in refused.output
    assert (f"Error: {cal}: made on the robot with firmware serial 'SIM-six-rod-0009', this one's is "
            f"'SIM-six-rod-0001': not applied; calibrate this robot, or give --calibration-serial SIM-six-rod-0001 "
            f"to use it on purpose") in refused.output
    assert tenslab.sim.attach(url).firmware.stats.motion_commands == 0
    moved = run("move", "--port", url, "--calibration", cal, "--calibration-serial", "SIM-six-rod-0001",
                "--ramp-speed", 50, "1-5=25")
    assert moved.exit_code == 0, moved.output


def test_every_numeric_experiment_key_has_a_range_and_the_format_lists_it():
    from pathlib import Path

    from tenslab.checks import _short
    from tenslab.experiments.schema import SECTIONS, STEP_KEYS
    doc = (Path(__file__).resolve().parents[1] / "docs" / "experiment-format.md").read_text()
    for section, keys in [*SECTIONS.items(), ("steps", STEP_KEYS)]:
        for key in keys:
            if key.kind in ("int", "float"):
                assert key.range is not None, f"{section}.{key.name} has no physical range"
                low, high, unit = key.range
                assert f"| `{section}.{key.name}` | {_short(low)} .. {_short(high)}" in doc, key.name


@pytest.mark.parametrize("args, words", [
    (("search", "mgmc", "--robot", "six-rod", "--step", "CO", "--generations", 10**9, "--samples", 1),
     "--generations 1000000000 is outside the physical range 1 .. 10000"),
    (("calibrate", "schedule", "--robot", "six-rod", "--margin", "-1"), "--margin -1.0 is outside the physical range 0 .. 10 cm"),
    (("calibrate", "--port", "sim://six-rod", "--robot", "six-rod", "--out", "x.toml", "--settle", "1e9"),
     "--settle 1000000000.0 is outside the physical range 0 .. 600 s"),
    (("sim", "serve", "--robot", "six-rod", "--port", 70000), "--port 70000 is outside the physical range 0 .. 65535"),
    (("probe", "--port", "sim://six-rod", "--timeout", "0"), "--timeout 0.0 is outside the physical range 0.001 .. 60 s"),
])
def test_a_numeric_option_out_of_range_is_one_line_naming_flag_value_and_range(args, words):
    one_line_error(run(*args), words)
