"""Solver results are values (issue 21 item 6): copies of the caller's buffers, read-only arrays,
inputs checked with one-line InvalidValue errors, scipy's OptimizeResult names, and concurrent
batched solves under numba's workqueue threading layer."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from tenslab.errors import InvalidValue, TenslabError
from tenslab.relax import relax
from tenslab.robots import load_robot

SIX = load_robot("six-rod")


def test_a_reused_actuation_and_stiffness_buffer_does_not_change_a_result():
    # the code review's case: d = 0.25 m on every six-rod edge is 37.2 J of spring energy; a
    # caller then reused its buffers (k doubled, d moved) and the lazily derived energy read 74.3 J
    d, k = np.full(SIX.n_edges, 0.25), SIX.k_eff.copy()
    batch = relax(SIX, d, k_eff=k)
    d[:] = 0.29
    k *= 2.0
    fresh = relax(SIX, np.full(SIX.n_edges, 0.25))
    assert batch.energy_springs[0] == pytest.approx(37.15, abs=0.01)
    assert batch.energy_springs[0] == pytest.approx(fresh.energy_springs[0], rel=1e-12)
    np.testing.assert_allclose(batch.spring_lengths, fresh.spring_lengths, atol=1e-12)
    np.testing.assert_allclose(batch.tensions, fresh.tensions, atol=1e-9)
    assert batch.d[0, 0] == 0.25 and batch.k_eff[0, 0] == SIX.k_eff[0]


def test_a_reused_batch_buffer_does_not_change_a_sample_read_later():
    d = np.full((2, SIX.n_edges), 0.25)
    batch = relax(SIX, d)
    spring = float(relax(SIX, d[0])[0].spring_lengths[0])  # 0.074 m
    d[:] = 0.2
    assert batch[1].spring_lengths[0] == pytest.approx(spring, abs=1e-12)


def test_every_array_a_result_keeps_or_derives_is_read_only():
    batch = relax(SIX, np.full(SIX.n_edges, 0.25))
    for name in ("d", "positions", "k_eff", "rest", "rod_lengths", "lengths", "tensions", "spring_lengths",
                 "energy_springs", "slack", "converged"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(batch, name)[...] = 0
    with pytest.raises(ValueError, match="read-only"):
        batch[0].positions[0, 0] = 1.0
    # and a result's arrays still feed another solve (copied there, no second kernel build)
    again = relax(SIX, batch.d, batch.positions, k_eff=batch.k_eff)
    assert again.converged.all()


@pytest.mark.parametrize("kwargs, words", [
    ({"d": np.zeros(3)}, "actuation d has shape (3,)"),
    ({"d": np.zeros((2, 3, 24))}, "actuation d has shape (2, 3, 24)"),
    ({"k_eff": np.ones(5)}, "k_eff has shape (5,)"),
    ({"l0_sum": np.ones((3, 24))}, "l0_sum has shape (3, 24)"),
    ({"x0": np.zeros((3, 3))}, "start positions x0 have shape (3, 3)"),
    ({"rod_length": np.ones(4)}, "rod_length has shape (4,)"),
    ({"dt": np.ones(3)}, "dt has shape (3,)"),
])
def test_wrong_shapes_are_one_line_invalid_values(kwargs, words):
    args = {"d": np.full(SIX.n_edges, 0.25), **kwargs}
    with pytest.raises(InvalidValue) as err:
        relax(SIX, args.pop("d"), **args)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_physically_meaningless_values_are_refused_naming_value_and_range():
    d = np.full(SIX.n_edges, 0.25)
    d[3] = -1.0
    with pytest.raises(InvalidValue) as err:
        relax(SIX, d)
    text = str(err.value)  # it used to "converge"
    assert f"edge {SIX.edge_name(3)}" in text and "= -1 m" in text and "d > -0.076 m" in text
    d[3] = np.nan
    with pytest.raises(InvalidValue, match=rf"d\[edge {SIX.edge_name(3)}\] is nan: it must be a finite length"):
        relax(SIX, d)
    k = SIX.k_eff.copy()
    k[5] = 0.0
    with pytest.raises(InvalidValue, match=rf"k_eff\[edge {SIX.edge_name(5)}\] is 0.0 N/m: it must be > 0"):
        relax(SIX, np.full(SIX.n_edges, 0.25), k_eff=k)
    with pytest.raises(InvalidValue, match=rf"k_eff\[sample 1, edge {SIX.edge_name(5)}\] is 0.0 N/m"):
        relax(SIX, np.full((2, SIX.n_edges), 0.25), k_eff=np.stack([SIX.k_eff, k]))
    with pytest.raises(InvalidValue, match="rod length -0.1 m .rod 0. must be > 0"):
        relax(SIX, np.full(SIX.n_edges, 0.25), rod_length=[-0.1] + [0.5] * 5)
    with pytest.raises(InvalidValue, match="dt must be a positive"):
        relax(SIX, np.full(SIX.n_edges, 0.25), dt=-1e-3)
    x0 = SIX.initial_positions.copy()
    x0[0, 0] = np.inf
    with pytest.raises(TenslabError, match="x0 contain NaN or infinite"):
        relax(SIX, np.full(SIX.n_edges, 0.25), x0)


def test_results_use_scipy_optimize_result_names():
    from tenslab.policies import load_policy
    policy = load_policy("table2-mgmc-co")
    batch = relax(SIX, np.stack([policy.d, policy.d]), policy.start_positions, max_iter=3)
    one = batch[0]
    assert one.success is False and one.status == "max_iter" and one.status_code == 1
    assert one.nit == one.iterations == 3 and "iteration budget of 3" in one.message
    assert not batch.success.any() and (batch.nit == 3).all()
    ok = relax(SIX, np.full(SIX.n_edges, 0.25))[0]
    assert ok.success is True and ok.status_code == 0
    assert ok.x is ok.positions or np.array_equal(ok.x, ok.positions)
    assert ok.fun == pytest.approx(ok.energy_springs)


def test_concurrent_batched_solves_under_the_workqueue_threading_layer():
    # without the solver's lock this aborted the process (exit 134: "Concurrent access has been detected")
    script = textwrap.dedent("""
        import threading, numpy as np, numba
        from tenslab.relax import relax
        from tenslab.robots import load_robot
        robots = [load_robot("six-rod"), load_robot("twelve-rod")]
        relax(robots[0], np.full((64, 24), 0.25))
        assert numba.threading_layer() == "workqueue", numba.threading_layer()
        failed = []
        def work(i):
            robot = robots[i % 2]
            rng = np.random.default_rng(i)
            for _ in range(4):
                d = rng.uniform(robot.d_min, robot.d_max, (96, robot.n_edges))
                batch = relax(robot, d, max_iter=2000)
                if len(batch) != 96 or not np.isfinite(batch.lengths).all():
                    failed.append(i)
        threads = [threading.Thread(target=work, args=(i,)) for i in range(6)]
        for t in threads: t.start()
        for t in threads: t.join()
        print("solved", 6 * 4 * 96, "failed", failed)
    """)
    env = {**os.environ, "NUMBA_THREADING_LAYER": "workqueue"}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "solved 2304 failed []" in done.stdout
