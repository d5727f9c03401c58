"""A person's stop reaches the robot they mean, or says it did not (issue 18, items 2, 3, 4, 7).

Real processes: a `tenslab run` child drives the robot and a `tenslab estop` child (the
person) stops it; the robot is a sim:// robot inside the run's process or a `sim serve`
robot in this process (so its latch is watched every millisecond)."""

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

import pytest
from click.testing import CliRunner
from runner_helpers import experiment_text, until_samples, write_experiment

import tenslab.sim
from tenslab import portowner as owner
from tenslab import simstate
from tenslab.cli import main
from tenslab.drivers import Link, connect
from tenslab.errors import TenslabError
from tenslab.robots import load_robot
from tenslab.sim import SimConfig, SimRobot
from tenslab.sim.server import SimServer

SLOW = 'policy = "table2-mgmc-co"\nrepeat = 20'


@pytest.fixture
def runtime(monkeypatch):
    """A lock folder of this test alone (short: a Unix socket's path is at most 107 bytes), so no
    other test's robot is a holder here."""
    path = tempfile.mkdtemp(prefix="r", dir="/tmp")
    monkeypatch.setenv("XDG_RUNTIME_DIR", path)
    return path


def _tenslab(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "tenslab.cli", *args], text=True,
                            env={**os.environ, "TENSLAB_TRACE": "1"}, **kwargs)


def _run(runs, *args):
    return _tenslab("run", *args, "--runs-dir", str(runs), "-q", stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)



def _person_estop(*args, timeout=30):
    """`tenslab estop ...` as a person runs it: a new process; (exit code, stdout + stderr, seconds)."""
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "tenslab.cli", "estop", *args], capture_output=True, text=True,
                          timeout=timeout)
    return done.returncode, done.stdout + done.stderr, time.monotonic() - started


def _journal(runs):
    (folder,) = runs.iterdir()
    manifest = json.loads((folder / "manifest.json").read_text())
    return folder, manifest, [json.loads(line) for line in (folder / "journal.jsonl").read_text().splitlines() if line]


def _ended(child):
    try:
        return child.wait(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
        child.stderr.read()


def test_estop_sim_six_rod_stops_the_default_run(tmp_path, runtime):
    """The README's spelling during `tenslab run` (default experiment, sim://six-rod?seed=1&speed=0.1)."""
    runs = tmp_path / "runs"
    child = _run(runs)
    try:
        until_samples(child, 2)
        code, said, seconds = _person_estop("--port", "sim://six-rod")
        assert code == 0 and "emergency stop latched; state ESTOP" in said and f"process {child.pid}" in said, said
        assert _ended(child) != 0  # the run stopped: never completed behind a reported stop
    finally:
        if child.poll() is None:
            child.kill()
    _, manifest, records = _journal(runs)
    assert manifest["status"] == "failed" and "ESTOP" in manifest["reason"]
    (request,) = [r for r in records if r.get("event") == "estop_request"]
    assert request["ok"] and not request["late"] and request["state"] == "ESTOP"
    print(f"\nsim://six-rod during the default run: stopped; the estop process took {seconds * 1000:.0f} ms")


def test_several_holders_are_listed_and_nothing_is_sent(runtime):
    asked = []
    estop = lambda: asked.append(1) or {"reply": "OK", "state": "ESTOP"}  # noqa: E731
    held = [owner.claim(f"sim://six-rod?seed={seed}&speed=0.5", estop) for seed in (3, 4)]
    try:
        result = CliRunner().invoke(main, ["estop", "--port", "sim://six-rod"], color=True)
        assert result.exit_code == 1 and "NOT stopped" in result.output and "\x1b[31m" in result.output
        assert "sim://six-rod?seed=3" in result.output and "sim://six-rod?seed=4" in result.output
        assert asked == []
        one = CliRunner().invoke(main, ["estop", "--port", "sim://six-rod?speed=0.1&seed=04"])  # another spelling
        assert one.exit_code == 0 and "latched; state ESTOP" in one.output and asked == [1], one.output
    finally:
        for h in held:
            owner.release(h, estop)


def test_a_second_process_cannot_take_a_held_sim_robot(runtime):
    estop = lambda: {"state": "ESTOP"}  # noqa: E731
    held = owner.claim("sim://six-rod?seed=7&speed=0.1", estop)
    try:
        probe = subprocess.run([sys.executable, "-m", "tenslab.cli", "probe", "--port", "sim://six-rod?seed=7"],
                               capture_output=True, text=True, timeout=60)
        assert probe.returncode == 1 and f"in use by process {os.getpid()}" in probe.stdout + probe.stderr
    finally:
        owner.release(held, estop)


def test_sim_sigkill_then_a_persons_estop_then_resume_is_refused_and_nothing_moves(tmp_path, runtime):
    url = "sim://six-rod?seed=5&speed=0.2&watchdog=5"
    runs = tmp_path / "runs"
    child = _run(runs, str(write_experiment(tmp_path, experiment_text(url, SLOW))))
    until_samples(child, 3)
    child.kill()
    _ended(child)
    code, said, _ = _person_estop("--port", "sim://six-rod")  # nobody holds it: its stored state is stopped
    assert code == 0 and "stored state of simulated robot sim://six-rod?seed=5" in said, said
    folder, _, _ = _journal(runs)
    resumed = CliRunner().invoke(main, ["run", "--resume", str(folder), "-q"])
    assert resumed.exit_code != 0 and "did not latch it" in resumed.output, resumed.output
    sim = tenslab.sim.attach(url)  # the resumed run's robot (in this process)
    assert {"ESTOP", "WDOG"} <= sim.firmware.latches  # the person's stop; the killed run's watchdog
    assert sim.firmware.stats.motion_commands == 0 and sim.firmware.stats.estops == 1
    tenslab.sim.discard(url)


def test_a_sim_robot_keeps_latches_boot_and_count_between_processes(runtime):
    url = "sim://six-rod?seed=6&speed=0.5"
    with connect(url) as driver:  # acknowledges the power-on (RESET), then a stop
        driver.estop()
        boot = driver.handshake.boot
    tenslab.sim.discard(url)  # the process's robot is gone; its stored state is not
    probe = subprocess.run([sys.executable, "-m", "tenslab.cli", "probe", "--port", "sim://six-rod?seed=6", "--json"],
                           capture_output=True, text=True, timeout=60)
    status = json.loads(probe.stdout)
    assert status["handshake"]["boot"] == int(boot) and status["handshake"]["serial"] == "SIM-six-rod-0006"
    assert status["status"]["latches"] == ["ESTOP"]  # no RESET: the robot stayed powered; no WDOG: closed with BYE


def _served_run(tmp_path):
    sim = SimRobot(load_robot("six-rod"), SimConfig(speed=0.2, watchdog=5.0))
    server = SimServer(sim).start()
    runs = tmp_path / "runs"
    return sim, server, runs, _run(runs, str(write_experiment(tmp_path, experiment_text(server.url, SLOW))))


def test_a_frozen_owner_of_a_served_robot_is_gone_around_within_3_s(tmp_path, runtime):
    sim, server, runs, child = _served_run(tmp_path)
    try:
        until_samples(child, 5)
        os.kill(child.pid, signal.SIGSTOP)
        started = time.monotonic()
        latched = []
        watch = threading.Thread(target=lambda: latched.append(_wait_latch(sim, started)), daemon=True)
        watch.start()
        code, said, seconds = _person_estop("--port", server.url)
        watch.join(5)
        assert code == 0 and "latched; state ESTOP, sent to the robot itself" in said and "did not answer" in said, said
        assert latched and latched[0] < 3.0 and seconds < 3.0
        os.kill(child.pid, signal.SIGCONT)
        assert _ended(child) != 0
    finally:
        os.kill(child.pid, signal.SIGCONT) if child.poll() is None else None
        if child.poll() is None:
            child.kill()
        server.stop()
    _, manifest, records = _journal(runs)
    assert manifest["status"] == "failed"
    (request,) = [r for r in records if r.get("event") == "estop_request"]
    assert request["late"] and request["late_s"] > owner.ANSWER_WAIT_S and "late" in request["text"]
    print(f"\nSIGSTOP'd owner, socket://: latched {latched[0] * 1000:.0f} ms after `tenslab estop` started "
          f"(the command took {seconds * 1000:.0f} ms); the run journalled the request {request['late_s']:.2f} s late")


def _wait_latch(sim, started, limit=10.0):
    while time.monotonic() - started < limit:
        if "ESTOP" in sim.firmware.latches:
            return time.monotonic() - started
        time.sleep(0.001)
    return float("inf")


def test_a_frozen_owner_of_a_sim_robot_gets_the_stop_from_its_stored_state(tmp_path, runtime):
    url = "sim://six-rod?seed=8&speed=0.2&watchdog=5"
    runs = tmp_path / "runs"
    child = _run(runs, str(write_experiment(tmp_path, experiment_text(url, SLOW))))
    try:
        until_samples(child, 5)
        os.kill(child.pid, signal.SIGSTOP)
        code, said, _ = _person_estop("--port", "sim://six-rod?seed=8")
        assert code == 1 and "NOT stopped" in said and "waits in the simulated robot's stored state" in said, said
        assert f"kill {child.pid}" in said
        os.kill(child.pid, signal.SIGCONT)
        assert _ended(child) != 0
    finally:
        if child.poll() is None:
            os.kill(child.pid, signal.SIGCONT)
            child.kill()
    _, manifest, records = _journal(runs)
    assert manifest["status"] == "failed" and "ESTOP" in manifest["reason"]
    assert any(r.get("event") == "estop_request" and r["late"] for r in records)
    stored = simstate.load(simstate.state_path(simstate.identity(url)))
    assert "ESTOP" in stored["latches"] and stored["estops"] >= 1


# -- the port owner's own defences (item 7) -----------------------------------------------

def test_three_idle_connections_do_not_delay_an_estop(runtime):
    url = "sim://six-rod?seed=9&speed=0.5"
    with Link.open(url, own=True, heartbeat=False):
        holder = owner.find_owner(url)
        idle = [socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) for _ in range(3)]
        for s in idle:
            s.connect(holder["socket"])  # and say nothing
        started = time.monotonic()
        answer = owner.request_owner(holder, "ESTOP")
        took = time.monotonic() - started
        for s in idle:
            s.close()
    assert answer["ok"] and answer["state"] == "ESTOP" and took < 0.5, (answer, took)
    assert "ESTOP" in tenslab.sim.attach(url).firmware.latches
    tenslab.sim.discard(url)
    print(f"\nESTOP past three idle connections: answered in {took * 1000:.0f} ms")


def test_a_stranger_answering_on_the_socket_is_not_a_stop(runtime):
    """A live lock naming another process, and a socket this process serves saying {"ok": true}."""
    url = "socket://127.0.0.1:9"  # nothing listens there: going around the owner fails too
    lock_path, sock_path = owner._paths(url)
    fake = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    fake.bind(sock_path)
    fake.listen(4)

    def answer():
        while True:
            try:
                client, _ = fake.accept()
            except OSError:
                return
            with client:
                try:
                    client.recv(128)
                    client.sendall(b'{"ok": true, "state": "ESTOP", "pid": 1}\n')
                except OSError:
                    pass  # the asker hung up on a stranger

    threading.Thread(target=answer, daemon=True).start()
    with open(lock_path, "w") as lock:
        import fcntl
        fcntl.flock(lock, fcntl.LOCK_EX)
        json.dump({"pid": os.getppid(), "command": "tenslab run", "url": url, "key": owner.port_key(url),
                   "socket": sock_path}, lock)
        lock.flush()
        result = CliRunner().invoke(main, ["estop", "--port", url, "--timeout", "0.05", "--retries", "0"])
    fake.close()
    assert result.exit_code == 1 and "NOT stopped" in result.output and "latched" not in result.output
    assert "not trusted" in result.output and f"process {os.getpid()}" in result.output


@pytest.fixture
def no_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    return tmp_path / f"tenslab-{os.getuid()}"


def test_the_fallback_folder_is_made_private(no_xdg):
    assert owner.runtime_dir() == str(no_xdg)
    assert (no_xdg.stat().st_mode & 0o777) == 0o700 and no_xdg.stat().st_uid == os.getuid()


@pytest.mark.parametrize("plant", ["mode 0777", "symlink", "other user"])
def test_an_untrusted_fallback_folder_is_refused_in_one_line(no_xdg, tmp_path, plant):
    if plant == "mode 0777":
        no_xdg.mkdir()
        no_xdg.chmod(0o777)
    elif plant == "symlink":
        (tmp_path / "elsewhere").mkdir(mode=0o700)
        no_xdg.symlink_to(tmp_path / "elsewhere")
    else:
        if os.getuid() != 0:
            pytest.skip("needs root to make a folder another user owns")
        no_xdg.mkdir(mode=0o700)
        os.chown(no_xdg, 65534, 65534)
    with pytest.raises(TenslabError, match="not trusted") as refused:
        owner.runtime_dir()
    assert "\n" not in str(refused.value) and str(no_xdg) in str(refused.value)
    result = CliRunner().invoke(main, ["estop", "--port", "socket://127.0.0.1:9"])
    assert result.exit_code == 1 and "not trusted" in result.output


def test_a_symlink_at_the_lock_path_is_not_followed(no_xdg, tmp_path):
    url = "socket://127.0.0.1:9"
    lock_path, _ = owner._paths(url)
    target = tmp_path / "precious"
    target.write_text("keep me")
    os.symlink(target, lock_path)
    with pytest.raises(TenslabError, match="symbolic link"):
        owner.claim(url, lambda: {})
    assert target.read_text() == "keep me"


def test_a_stored_sim_robot_is_stopped_and_cleared_by_the_short_spelling(runtime):
    url = "sim://six-rod?seed=11&speed=0.5"
    Link.open(url, own=True, heartbeat=False).close()  # the robot has run once: it has a stored state
    tenslab.sim.discard(url)
    stopped = CliRunner().invoke(main, ["estop", "--port", "sim://six-rod"])
    assert stopped.exit_code == 0 and "stored state of simulated robot sim://six-rod?seed=11" in stopped.output
    path = simstate.state_path(simstate.identity(url))
    assert "ESTOP" in simstate.load(path)["latches"]
    cleared = CliRunner().invoke(main, ["estop", "--port", "sim://six-rod", "--clear"])
    assert cleared.exit_code == 0 and "cleared" in cleared.output, cleared.output
    assert "ESTOP" not in simstate.load(path)["latches"]
    tenslab.sim.discard_all()

    Link.open("sim://six-rod?seed=12", own=True, heartbeat=False).close()  # a second stored six-rod
    tenslab.sim.discard_all()
    ambiguous = CliRunner().invoke(main, ["estop", "--port", "sim://six-rod"])
    assert ambiguous.exit_code == 1 and "NOT stopped" in ambiguous.output
    assert "sim://six-rod?seed=11" in ambiguous.output and "sim://six-rod?seed=12" in ambiguous.output
    assert "ESTOP" not in simstate.load(path)["latches"]  # nothing was stopped


def test_a_stop_written_to_the_stored_state_reaches_a_robot_still_alive_in_a_process(runtime):
    """A session that closed its link keeps its robot in memory (a notebook): nobody holds the
    port, so the estop writes the stored state, and that robot latches on its next frame."""
    url = "sim://six-rod?seed=13&speed=0.5"
    runner = CliRunner()
    assert runner.invoke(main, ["probe", "--port", url]).exit_code == 0  # the robot now lives here
    stopped = runner.invoke(main, ["estop", "--port", url])
    assert stopped.exit_code == 0 and "stored state" in stopped.output
    refused = runner.invoke(main, ["move", "--port", url, "1-5=25"])
    assert refused.exit_code != 0 and "ESTOP" in refused.output
    sim = tenslab.sim.attach(url)
    assert "ESTOP" in sim.firmware.latches and sim.firmware.stats.estops == 1 and sim.firmware.stats.motion_commands == 0
    tenslab.sim.discard(url)


def test_stopping_a_stored_sim_robot_while_another_of_its_kind_runs_says_so(runtime):
    estop = lambda: {"reply": "OK", "state": "ESTOP"}  # noqa: E731
    held = owner.claim("sim://six-rod?seed=1&speed=0.1", estop)  # the default run's robot
    try:
        result = CliRunner().invoke(main, ["estop", "--port", "sim://six-rod?seed=2"], color=True)
    finally:
        owner.release(held, estop)
    assert result.exit_code == 1 and "stored state of simulated robot sim://six-rod?seed=2" in result.output
    assert "NOT stopped" in result.output and "sim://six-rod?seed=1" in result.output and "\x1b[31m" in result.output


def test_an_estop_through_the_owner_imports_only_its_light_path(runtime):
    """A person's stop time is mostly start-up: the estop process asks the owner having imported
    neither numpy, pyserial, the drivers nor the other commands' shared module (cli/common)."""
    asked = []
    estop = lambda: asked.append(1) or {"reply": "OK", "state": "ESTOP"}  # noqa: E731
    held = owner.claim("sim://six-rod?seed=11&speed=0.5", estop)
    try:
        code = ("import sys\nfrom tenslab.cli import main\ntry:\n    main(['estop', '--port', 'sim://six-rod'])\n"
                "except SystemExit as e:\n    print('exit', e.code)\nprint(' '.join(sorted(sys.modules)), file=sys.stderr)")
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        assert "emergency stop latched; state ESTOP" in done.stdout and asked == [1], done.stdout + done.stderr
        modules = set(done.stderr.split())
        assert "tenslab.cli.estop_cmd" in modules
        heavy = {"numpy", "serial", "tenslab.drivers.link", "tenslab.cli.common", "tenslab.cli.hardware_cmd",
                 "tenslab.relax.options", "tenslab.sim", "hashlib", "_hashlib"}
        assert not heavy & modules, heavy & modules
    finally:
        owner.release(held, estop)
