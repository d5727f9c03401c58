"""Run folders when things go wrong (issue 10): kills during the finishing writes, Ctrl-C in
them, damaged folders, a full disk, a read-only runs folder, resuming on a new port, run
names, the default settle tolerance. Everything runs through the real serial stack (real
pyserial on sim:// or a served simulated robot); disks are real file systems (tmpfs), mounted
in a mount namespace of the test's own (a user namespace without root).
"""

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner
from runner_helpers import experiment_text, sim_url, write_experiment

from tenslab.cli import main
from tenslab.experiments.loader import load_experiment
from tenslab.runner import session
from tenslab.runner.store import RunFolder

RUN_FILES = ("manifest.json", "journal.jsonl", "samples.parquet", "report.md", "recording.rrd", "experiment.toml")


def _one_line_error(result, *names):
    """A CLI failure in one line (no traceback) that names every one of `names`."""
    assert result.exit_code == 1, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    assert "Traceback" not in result.output
    for name in names:
        assert str(name) in lines[0], (name, lines[0])
    return lines[0]


def _files_complete(folder: Path) -> None:
    for name in RUN_FILES:
        assert (folder / name).stat().st_size > 0, name
    samples = [json.loads(ln) for ln in (folder / "journal.jsonl").read_text().splitlines()]
    n_samples = sum(r["kind"] == "sample" for r in samples)
    assert len(pd.read_parquet(folder / "samples.parquet")) == n_samples * 24
    assert "status: **completed**" in (folder / "report.md").read_text()


# -- item 5: the finishing writes ------------------------------------------------------------------
# Where the child is killed: after a trace line (what it just made durable) plus a delay (s).
# The boundaries of every finishing write, and points inside the gaps between them.
KILL_POINTS = [("kind=run_end", 0.0), ("kind=run_end", 0.15), ("wrote samples.parquet", 0.0),
               ("wrote report.md", 0.0), ("wrote recording.rrd", 0.0), ("wrote recording.rrd", 0.008),
               ("wrote manifest.json", 0.0)]


def _run_and_signal(tmp: Path, after: str, delay: float, signum: int):
    """A real `tenslab run` on sim://, sent `signum` `delay` s after it traced `after`."""
    tmp.mkdir()
    exp = write_experiment(tmp, experiment_text(sim_url(watchdog=10)))  # a loaded machine must not trip it
    env = {**os.environ, "TENSLAB_TRACE": "1"}
    child = subprocess.Popen([sys.executable, "-m", "tenslab.cli", "run", str(exp), "--runs-dir", str(tmp / "runs"),
                              "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    seen, rest = False, []
    for line in child.stderr:
        if not seen and after in line:
            seen = True
            time.sleep(delay)
            child.send_signal(signum)
        elif seen:
            rest.append(line)
    code = child.wait(timeout=300)
    (folder,) = (tmp / "runs").iterdir()
    return folder, code, seen, "".join(rest)


def test_a_kill_during_the_finishing_writes_never_leaves_completed_without_its_files(tmp_path):
    with ThreadPoolExecutor(3) as pool:
        results = list(pool.map(lambda n_point: _run_and_signal(tmp_path / f"k{n_point[0]}", *n_point[1],
                                                                signal.SIGKILL), enumerate(KILL_POINTS)))
    states = []
    for (after, delay), (folder, code, seen, _) in zip(KILL_POINTS, results):
        assert seen, after
        on_disk = json.loads((folder / "manifest.json").read_text())["status"]
        states.append(f"{after}+{delay * 1000:g}ms: exit {code}, manifest {on_disk}")
        if on_disk == "completed":
            _files_complete(folder)  # the manifest is written last
        run = RunFolder.open(folder)  # the journal ends with run_end: the writes are finished from it
        run_end = run.records()[-1]
        assert run.status == run_end["status"] == "completed", (states[-1], run_end)
        _files_complete(folder)
        assert not list(folder.glob(".*.tmp"))  # no temporary file left behind
        assert run.records()[-1]["kind"] == "run_end"
    print("\n".join(states))
    assert any("manifest running" in s for s in states)  # some kills did land inside the window


def test_ctrl_c_during_the_finishing_writes_waits_for_them(tmp_path):
    points = [("kind=run_end", 0.0), ("wrote samples.parquet", 0.0)]
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda n_point: _run_and_signal(tmp_path / f"c{n_point[0]}", *n_point[1],
                                                                signal.SIGINT), enumerate(points)))
    for (after, _), (folder, code, seen, stderr) in zip(points, results):
        assert seen and code == 0, (after, code, stderr)
        assert "Aborted!" not in stderr and "Traceback" not in stderr
        assert "SIGINT came while the run's files were written" in stderr
        assert json.loads((folder / "manifest.json").read_text())["status"] == "completed"
        _files_complete(folder)


def test_report_and_runs_rebuild_a_derived_file_that_is_missing(tmp_path):
    exp = load_experiment(write_experiment(tmp_path, experiment_text(sim_url())))
    out = session.start(exp, runs_dir=tmp_path / "runs")
    folder = out.run.path
    report = (folder / "report.md").read_text()
    frame = pd.read_parquet(folder / "samples.parquet")
    for name in ("samples.parquet", "report.md", "recording.rrd"):
        (folder / name).unlink()
    listed = CliRunner().invoke(main, ["runs", "--runs-dir", str(tmp_path / "runs")])
    assert listed.exit_code == 0 and "completed" in listed.output
    assert (folder / "report.md").read_text() == report
    pd.testing.assert_frame_equal(pd.read_parquet(folder / "samples.parquet"), frame)
    assert (folder / "recording.rrd").stat().st_size > 0
    (folder / "samples.parquet").unlink()
    shown = CliRunner().invoke(main, ["report", str(folder)])
    assert shown.output == report and (folder / "samples.parquet").exists()


# -- item 6: damaged run folders ---------------------------------------------------------------------
def _failed_run(tmp_path) -> Path:
    """A failed run, made fast: its port does not exist (nothing was commanded)."""
    exp = load_experiment(write_experiment(tmp_path, experiment_text("/dev/ttyNOPE-tenslab")))
    out = session.start(exp, runs_dir=tmp_path / "runs")
    assert out.status == "failed" and "cannot" in out.reason
    return out.run.path


DAMAGES = {
    "manifest-not-utf8": (lambda f: (f / "manifest.json").write_bytes(b"\xff\xfe{" + (f / "manifest.json").read_bytes()),
                          "not UTF-8"),
    "journal-line-corrupt": (lambda f: (f / "journal.jsonl").write_text(
        (f / "journal.jsonl").read_text().replace('"kind"', '"kind', 1)), "line 1 is not valid JSON"),
    "manifest-no-edges": (lambda f: (f / "manifest.json").write_text(json.dumps(
        {k: v for k, v in json.loads((f / "manifest.json").read_text()).items() if k != "edges"})), "'edges'"),
    "experiment-missing": (lambda f: (f / "experiment.toml").unlink(), "experiment.toml: missing"),
    "manifest-no-experiment": (lambda f: (f / "manifest.json").write_text(json.dumps(
        {k: v for k, v in json.loads((f / "manifest.json").read_text()).items() if k != "experiment"})),
        "'experiment'"),
}


def test_one_damaged_folder_is_listed_as_damaged_and_the_rest_are_listed(tmp_path):
    good = _failed_run(tmp_path)
    runs = good.parent
    folders = {}
    for name, (damage, _) in DAMAGES.items():
        folders[name] = runs / f"{good.name}-{name}"
        shutil.copytree(good, folders[name])
        damage(folders[name])
    listed = CliRunner().invoke(main, ["runs", "--runs-dir", str(runs)])
    assert listed.exit_code == 0 and "Traceback" not in listed.output, listed.output
    lines = {ln.split()[0]: ln for ln in listed.output.splitlines()[1:]}
    assert set(lines) == {good.name, *(f.name for f in folders.values())}
    assert " failed " in lines[good.name]
    for name, (_, why) in DAMAGES.items():
        line = lines[folders[name].name]
        if name == "experiment-missing":  # listed as it is: only resuming needs the experiment
            assert " failed " in line
            continue
        assert " damaged " in line and why in line, line
    as_json = json.loads(CliRunner().invoke(main, ["runs", "--runs-dir", str(runs), "--json"]).output)
    assert sorted(r["status"] for r in as_json).count("damaged") == len(DAMAGES) - 1

    for name, (_, why) in DAMAGES.items():
        folder = str(folders[name])
        if name != "experiment-missing":
            _one_line_error(CliRunner().invoke(main, ["report", folder]), why)
        _one_line_error(CliRunner().invoke(main, ["run", "--resume", folder, "-q"]), why)


# -- a file system the test can fill or make read-only (tmpfs) -----------------------------------------
# Mounting needs root, so such a test runs again in a mount namespace of its own (with a user
# namespace, where any user is root of its own mounts: `unshare --user --map-root-user`); its
# mounts never outlive it. Without root, tmpfs's size cannot be changed there (the kernel
# refuses the remount), so space is freed by moving the files to a bigger tmpfs at the same path.
_IN_NAMESPACE = "TENSLAB_TEST_MOUNT_NAMESPACE"


def _ran_in_own_mount_namespace(request) -> bool:
    """Run this test again in a mount namespace of its own (True: it ran, and passed)."""
    if os.environ.get(_IN_NAMESPACE):
        return False
    user = [] if os.geteuid() == 0 else ["--user", "--map-root-user"]
    command = ["unshare", *user, "--mount", sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider",
               request.node.nodeid]
    done = subprocess.run(command, cwd=request.config.rootpath, env={**os.environ, _IN_NAMESPACE: "1"},
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "1 passed" in done.stdout and "skipped" not in done.stdout, (  # not skipped
        f"{' '.join(command)}:\n{done.stdout[-4000:]}\n{done.stderr[-2000:]}")
    return True


def _mount(*args) -> None:
    subprocess.run(["mount", *args], check=True, capture_output=True)


@contextlib.contextmanager
def _tmpfs(path: Path, size: str):
    path.mkdir(parents=True, exist_ok=True)
    _mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path))
    yield path


def _read_only(path: Path) -> None:
    _mount("--bind", str(path), str(path))  # a bind mount's read-only flag a user namespace may set
    _mount("-o", "remount,bind,ro", str(path))


def _grow(path: Path, size: str) -> None:
    """Space again: the files move to a bigger tmpfs mounted at the same path."""
    keep = path.with_name(path.name + "-kept")
    shutil.copytree(path, keep, symlinks=True)
    subprocess.run(["umount", str(path)], check=True)
    _mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path))
    shutil.copytree(keep, path, symlinks=True, dirs_exist_ok=True)


def test_a_read_only_runs_folder_is_one_line_and_its_runs_are_listed(tmp_path, request):
    if _ran_in_own_mount_namespace(request):
        return
    source = _failed_run(tmp_path)
    with _tmpfs(tmp_path / "ro", "4m") as ro:
        shutil.copytree(source, ro / source.name)
        running = ro / f"{source.name}-running"
        shutil.copytree(source, running)
        manifest = json.loads((running / "manifest.json").read_text())
        (running / "manifest.json").write_text(json.dumps(manifest | {"status": "running"}))
        _read_only(ro)
        listed = CliRunner().invoke(main, ["runs", "--runs-dir", str(ro)])
        assert listed.exit_code == 0, listed.output
        assert f"{source.name} " in listed.output and " failed " in listed.output
        (line,) = [ln for ln in listed.output.splitlines() if ln.startswith(running.name)]
        assert " damaged " in line and "Read-only file system" in line
        exp = write_experiment(tmp_path, experiment_text(sim_url()))
        _one_line_error(CliRunner().invoke(main, ["run", str(exp), "--runs-dir", str(ro), "-q"]), ro,
                        "Read-only file system")
        _one_line_error(CliRunner().invoke(main, ["run", str(exp), "--runs-dir", str(ro / "new"), "-q"]), ro)


# -- item 7: a full disk -------------------------------------------------------------------------------
def test_a_full_disk_during_a_run_stops_the_robot_says_so_and_the_run_resumes(tmp_path, request):
    if _ran_in_own_mount_namespace(request):
        return
    from tenslab.robots import load_robot
    from tenslab.sim import SimConfig, SimRobot
    from tenslab.sim.server import SimServer
    sim = SimRobot(load_robot("six-rod"), SimConfig(seed=3, speed=0.2))
    server = SimServer(sim).start()
    try:
        exp = write_experiment(tmp_path, experiment_text(server.url, 'policy = "table2-mgmc-co"\nrepeat = 3'))
        with _tmpfs(tmp_path / "small", "96k") as small:
            result = CliRunner().invoke(main, ["run", str(exp), "--runs-dir", str(small), "-q"])
            assert result.exit_code == 1, result.output
            assert "Traceback" not in result.stderr and "Traceback" not in result.output
            (line,) = [ln for ln in result.stderr.splitlines() if ln.startswith("run failed")]
            assert "disk full: cannot write" in line and str(small) in line
            assert "ESTOP" in sim.firmware.latches  # the robot was stopped
            (folder,) = small.iterdir()
            journal = [json.loads(ln) for ln in (folder / "journal.jsonl").read_text().splitlines(keepends=True)
                       if ln.endswith("\n")]
            assert [r["seq"] for r in journal] == list(range(1, len(journal) + 1))  # nothing torn or skipped
            assert any(r["kind"] == "sample" for r in journal)  # what could be recorded was
            listed = CliRunner().invoke(main, ["runs", "--runs-dir", str(small)])  # still full: said, not a traceback
            assert listed.exit_code == 0 and "Traceback" not in listed.output, listed.output
            if journal[-1]["kind"] == "run_end":  # the finishing writes wait for space
                assert " damaged " in listed.output and "disk full" in listed.output
            _grow(small, "8m")  # space again: the run is resumed where it stopped
            assert RunFolder.open(folder).status in ("failed", "interrupted")
            cleared = CliRunner().invoke(main, ["estop", "--port", server.url, "--clear"])  # a person clears it
            assert cleared.exit_code == 0, cleared.output
            resumed = CliRunner().invoke(main, ["run", "--resume", str(folder), "-q"])
            assert resumed.exit_code == 0, resumed.output
            _files_complete(folder)
            attempts = json.loads((folder / "manifest.json").read_text())["attempts"]
            assert attempts[-1]["status"] == "completed"
            if journal[-1]["kind"] == "run_end":  # the first attempt's end was recorded: its reason is kept
                assert attempts[0]["reason"].startswith("disk full")
    finally:
        server.stop()


# -- item 9: resuming on another port --------------------------------------------------------------
class _StopAtFirstDeformation:
    def handle(self, r):
        if r["kind"] == "sample" and r["stage"] == "deformation":
            raise KeyboardInterrupt


def test_resume_on_a_new_port_checks_that_it_is_the_same_robot(tmp_path):
    url = lambda: sim_url(watchdog=5)  # noqa: E731 (a loaded machine must not trip the watchdog here)
    exp = load_experiment(write_experiment(tmp_path, experiment_text(url())))  # seed 1
    first = session.start(exp, runs_dir=tmp_path / "runs", progress=_StopAtFirstDeformation())
    assert first.status == "interrupted", first.reason
    folder = str(first.run.path)
    other = url().replace("seed=1", "seed=2")  # another robot: serial SIM-six-rod-0002
    refused = CliRunner().invoke(main, ["run", "--resume", folder, "--port", other, "-q"])
    assert refused.exit_code == 1
    assert "serial 'SIM-six-rod-0002'" in refused.output and "'SIM-six-rod-0001'" in refused.output
    assert "nothing was commanded" in refused.output
    same = url()  # the same robot (seed 1) under another port name, as after replugging
    done = CliRunner().invoke(main, ["run", "--resume", folder, "--port", same, "-q"])
    assert done.exit_code == 0, done.output
    attempts = json.loads((first.run.path / "manifest.json").read_text())["attempts"]
    assert [a["status"] for a in attempts] == ["interrupted", "failed", "completed"]
    assert attempts[2]["port"] == same
    # a resumed, completed run's report does not say the robot is still stopped
    report = (first.run.path / "report.md").read_text()
    assert "- stopped:" not in report and "- attempt 1 stopped: Ctrl-C" in report


def test_a_failed_run_on_a_port_that_does_not_exist_resumes_on_another(tmp_path):
    exp = write_experiment(tmp_path, experiment_text(sim_url()))
    runs = tmp_path / "runs"
    failed = CliRunner().invoke(main, ["run", str(exp), "--port", "/dev/ttyNOPE-tenslab", "--runs-dir", str(runs)])
    assert failed.exit_code == 1 and "Traceback" not in failed.output
    (folder,) = runs.iterdir()
    assert f"resume it with: tenslab run --resume {folder} --port URL" in failed.stderr
    done = CliRunner().invoke(main, ["run", "--resume", str(folder), "--port", sim_url(), "-q"])
    assert done.exit_code == 0, done.output
    _files_complete(folder)


# -- items 11, 12: one-line errors naming the value --------------------------------------------------
@pytest.mark.parametrize("name", ["a/b", "../../escape", "/abs/path", ".", "..", ".hidden", "tab\there", "x" * 101,
                                  "x" * 300, "sp ace", ""])
def test_a_run_name_that_is_not_allowed_is_one_line_naming_it(tmp_path, name):
    exp = write_experiment(tmp_path, experiment_text(sim_url()))
    result = CliRunner().invoke(main, ["run", str(exp), "--name", name, "--runs-dir", str(tmp_path / "runs")])
    line = _one_line_error(result, repr(name), "letters, digits")
    assert "--name" in line and not (tmp_path / "runs").exists()
    in_file = write_experiment(tmp_path, experiment_text(sim_url()).replace('name = "test"', f"name = {json.dumps(name)}"),
                               "named.toml")
    line = _one_line_error(CliRunner().invoke(main, ["run", str(in_file), "--runs-dir", str(tmp_path / "runs")]),
                           "experiment.name", repr(name))


def test_run_name_names_the_folder(tmp_path):
    text = experiment_text("none", source="manual").replace('source = "manual"', 'source = "manual"\nfile = "table3"')
    exp = write_experiment(tmp_path, text)
    result = CliRunner().invoke(main, ["run", str(exp), "--name", "bench_2.a", "--runs-dir", str(tmp_path / "runs")])
    assert result.exit_code == 0, result.output
    (folder,) = (tmp_path / "runs").iterdir()
    assert folder.name.endswith("-bench_2.a")


def test_a_policy_or_experiment_file_that_is_a_folder_or_not_utf8_is_one_line(tmp_path):
    folder = tmp_path / "a-folder.toml"
    folder.mkdir()
    binary = tmp_path / "latin1.toml"
    binary.write_bytes('[policy]\nname = "caf\xe9"\n'.encode("latin-1"))
    for path, why in ((folder, "is a folder"), (binary, "not UTF-8")):
        _one_line_error(CliRunner().invoke(main, ["policy", "show", str(path)]), path, why)
        _one_line_error(CliRunner().invoke(main, ["run", str(path), "--dry-run"]), path, why)
    steps = f'policy = "{folder}"'
    exp = write_experiment(tmp_path, experiment_text(sim_url(), steps))
    _one_line_error(CliRunner().invoke(main, ["run", str(exp), "--dry-run"]), folder, "is a folder")


# -- item 16: the default settle tolerance -------------------------------------------------------------
def test_an_experiment_without_settle_settles_on_the_simulated_robot(tmp_path):
    text = experiment_text(sim_url())
    start, end = text.index("[settle]"), text.index("[measure]")
    exp = load_experiment(write_experiment(tmp_path, text[:start] + text[end:]))
    assert exp.settle.tolerance_m == 0.005 and exp.settle.timeout_s == 10.0
    out = session.start(exp, runs_dir=tmp_path / "runs")
    settled = [r for r in out.run.records() if r["kind"] == "settled"]
    assert out.status == "completed" and len(settled) == 3
    assert all(r["settled"] and r["seconds"] < 5 for r in settled), settled


# -- item 17: the dry run's report -----------------------------------------------------------------
def test_a_dry_runs_report_does_not_count_samples_it_never_took():
    result = CliRunner().invoke(main, ["run", "table3", "--dry-run", "-q"])
    assert result.exit_code == 0, result.output
    assert "0 samples" not in result.output and "no robot was connected" in result.output
