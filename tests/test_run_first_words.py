"""`tenslab run` says at once what it is doing (issue 22 item 8): its first stderr line comes
before the heavy imports, and loading, recording, connecting and predicting are each named
before the first step's line."""

import subprocess
import sys


def test_run_names_what_it_does_before_the_first_step(tmp_path):
    done = subprocess.run([sys.executable, "-m", "tenslab", "run", "table3", "--runs-dir", str(tmp_path)],
                          capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    lines = done.stderr.splitlines()
    assert lines[0] == "tenslab run: loading experiment table3 (robot, policies, solver) ..."
    first_step = next(n for n, line in enumerate(lines) if "step 1/1" in line)
    before = "\n".join(lines[:first_step])
    wanted = ["opening the recording", "connecting to the robot on sim://six-rod", "predicting the first step"]
    positions = [before.find(w) for w in wanted]
    assert -1 not in positions and positions == sorted(positions), before


def test_quiet_run_says_nothing_on_stderr_before_its_result(tmp_path):
    done = subprocess.run([sys.executable, "-m", "tenslab", "run", "table3", "--dry-run", "--quiet"],
                          capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "tenslab run:" not in done.stderr and "| edge |" in done.stdout
