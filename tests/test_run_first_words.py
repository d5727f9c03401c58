"""`tenslab run` says at once what it is doing (issue 22 item 8): on a terminal its first
stderr line comes before the heavy imports, and recording, connecting and predicting are
each named before the first step's line."""

import os
import pty
import subprocess
import sys


def run_on_a_terminal(args, cwd) -> tuple[int, str]:
    """`python -m tenslab ARGS` with stderr on a pty (as a person sees it); (exit status, stderr)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "tenslab", *args], stdout=subprocess.DEVNULL, stderr=slave,
                            cwd=cwd)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    return proc.wait(timeout=600), b"".join(chunks).decode(errors="replace").replace("\r\n", "\n")


def test_run_names_what_it_does_before_the_first_step(tmp_path):
    status, stderr = run_on_a_terminal(["run", "table3", "--runs-dir", str(tmp_path)], tmp_path)
    assert status == 0, stderr
    lines = [line.rsplit("\r", 1)[-1].replace("\x1b[K", "") for line in stderr.splitlines()]
    assert lines[0] == "tenslab run: loading experiment table3 (robot, policies, solver) ...", lines[:3]
    first_step = next(n for n, line in enumerate(lines) if "step 1/1" in line)
    before = "\n".join(lines[:first_step])
    wanted = ["opening the recording", "connecting to the robot on sim://six-rod", "predicting the first step"]
    positions = [before.find(w) for w in wanted]
    assert -1 not in positions and positions == sorted(positions), before


def test_quiet_or_piped_run_says_nothing_before_its_result(tmp_path):
    for args in (["run", "table3", "--dry-run", "--quiet"], ["run", "table3", "--dry-run"]):
        done = subprocess.run([sys.executable, "-m", "tenslab", *args], capture_output=True, text=True, timeout=600,
                              cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        assert "tenslab run: loading" not in done.stderr and "| edge |" in done.stdout
