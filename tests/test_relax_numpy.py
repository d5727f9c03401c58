"""The numpy port of the kernel for a short-lived process's single solve (issue 22 item 10):
the same equilibrium as the compiled kernel, and `tenslab relax` never loads numba."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tenslab.relax import numpy_dr, relax, solver
from tenslab.robots import load_robot


def actuations(robot, n_random=12, seed=1):
    rng = np.random.default_rng(seed)
    return [robot.d_neutral, robot.d_min, robot.d_max, *(rng.uniform(robot.d_min, robot.d_max) for _ in range(n_random))]


class ShortLived:
    """relax() as a short-lived process runs it (numba not loaded), counting the numpy solves;
    `kernel(...)` relaxes with numba loaded, as a long process does."""

    def __init__(self, monkeypatch):
        import numba
        self.numba, self.calls, real = numba, [], numpy_dr.relax_one

        def counted(*args, **kwargs):
            self.calls.append(1)
            return real(*args, **kwargs)

        monkeypatch.setattr(solver, "_NUMPY_SINGLE", True)
        monkeypatch.delitem(sys.modules, "numba")  # (put back after the test)
        monkeypatch.setattr(numpy_dr, "relax_one", counted)

    def kernel(self, *args, **kwargs):
        sys.modules["numba"] = self.numba
        try:
            return relax(*args, **kwargs)
        finally:
            del sys.modules["numba"]


@pytest.fixture
def short(monkeypatch):
    return ShortLived(monkeypatch)


@pytest.mark.parametrize("name", ["six-rod", "twelve-rod"])
def test_the_numpy_path_finds_the_kernels_equilibrium(name, short):
    robot = load_robot(name)
    for d in actuations(robot):
        ours = relax(robot, d)[0]
        assert short.calls == [1], "the numpy path was not taken"
        kernel = short.kernel(robot, d)[0]
        tight = short.kernel(robot, d, tol=1e-11)[0]
        short.calls.clear()
        assert ours.status == kernel.status == "converged"
        assert abs(ours.iterations - kernel.iterations) <= 2  # the same scheme, step for step
        # the kernel is compiled with fastmath (sums reordered): equal to the tolerance, not bit for bit
        assert np.max(np.abs(ours.lengths - kernel.lengths)) < 1e-9
        assert np.max(np.abs(ours.positions - kernel.positions)) < 1e-9
        assert np.max(np.abs(ours.lengths - tight.lengths)) < 1e-7  # and both at the equilibrium
        assert np.array_equal(ours.slack, kernel.slack)


def test_the_numpy_path_takes_a_calibrated_spring_and_a_warm_start(short):
    robot = load_robot("six-rod")
    d = robot.d_neutral
    k = robot.k_eff * np.linspace(0.8, 1.2, robot.n_edges)
    start = short.kernel(robot, robot.d_max)[0].positions
    ours = relax(robot, d, start, k_eff=k)[0]
    kernel = short.kernel(robot, d, start, k_eff=k)[0]
    assert ours.status == kernel.status == "converged" and short.calls == [1]
    assert np.max(np.abs(ours.lengths - kernel.lengths)) < 1e-9


def test_what_the_numpy_path_does_not_model_goes_to_the_kernel(short):
    from tenslab.relax.scene import Scene
    robot = load_robot("six-rod")
    sys.modules["numba"] = short.numba  # the kernel is called: numba is loaded by then anyway
    relax(robot, robot.d_neutral, scene=Scene(gravity=True, ground=True))  # a ground
    relax(robot, np.stack([robot.d_neutral, robot.d_max]))  # a batch
    assert short.calls == []
    # and once numba is loaded, a single free-floating solve is the kernel's too
    relax(robot, robot.d_neutral)
    assert short.calls == []


def test_a_tenslab_relax_process_never_loads_numba_and_prints_the_kernels_lengths():
    code = ("import json, sys\n"
            "from tenslab.cli import main\n"
            "try:\n"
            "    main(['relax', '--robot', 'six-rod', '--policy', 'table2-mgmc-co', '--json'])\n"
            "except SystemExit:\n"
            "    pass\n"
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'llvmlite'))),"
            " file=sys.stderr)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stderr.strip().splitlines()[-1]) == []
    printed = json.loads(done.stdout)["edges"]
    # the six-rod: its rods never touch (the twelve-rod's solve has rod contact, the compiled
    # kernel's alone)
    robot = load_robot("six-rod")
    assert list(printed) == robot.edge_names("fig8c")  # the robot's edge order, in the policy's numbering
    d = np.array([e["d_m"] for e in printed.values()])
    kernel = relax(robot, d)[0]  # this process has numba: the compiled kernel
    assert np.max(np.abs(np.array([e["length_m"] for e in printed.values()]) - kernel.lengths)) < 1e-9
