"""The exact Jacobian of relaxed edge lengths and tensions against central finite differences
of the solver itself (an independent computation: relaxations, no linear algebra)."""

import numpy as np
import pytest

from tenslab.calibration.schedule import build_schedule
from tenslab.calibration.sensitivity import sensitivities
from tenslab.relax import relax
from tenslab.robots import load_robot

TOL = 1e-11


@pytest.mark.parametrize("robot_name", ["six-rod", "twelve-rod"])
def test_sensitivities_match_central_differences(robot_name):
    robot = load_robot(robot_name)
    rng = np.random.default_rng(3)
    d = build_schedule(robot, n_random=3).d[[0, 2, -4, -2]]  # neutral, one edge pulled, random, policy
    k = robot.k_eff * (1 + rng.uniform(-0.05, 0.05, robot.n_edges))
    l0 = robot.l0_sum + rng.uniform(-0.003, 0.003, robot.n_edges)
    base = relax(robot, d, tol=TOL, max_iter=100_000, k_eff=k, l0_sum=l0)
    assert base.converged.all()
    dl_rest, dl_logk, dt_rest, dt_logk = sensitivities(robot, base.positions, k, d + l0)
    worst = {}
    for e in (0, 7, robot.n_edges - 1):
        unit = np.eye(robot.n_edges)[e]
        for name, h, kw_plus, kw_minus, analytic_l, analytic_t in (
                ("rest", 1e-6, dict(k_eff=k, l0_sum=l0 + 1e-6 * unit), dict(k_eff=k, l0_sum=l0 - 1e-6 * unit),
                 dl_rest[:, :, e], dt_rest[:, :, e]),
                ("ln k", 1e-6, dict(k_eff=k * np.exp(1e-6 * unit), l0_sum=l0), dict(k_eff=k * np.exp(-1e-6 * unit), l0_sum=l0),
                 dl_logk[:, :, e], dt_logk[:, :, e])):
            plus = relax(robot, d, base.positions, tol=TOL, max_iter=100_000, **kw_plus)
            minus = relax(robot, d, base.positions, tol=TOL, max_iter=100_000, **kw_minus)
            fd_l = (plus.lengths - minus.lengths) / (2 * h)
            fd_t = (plus.tensions - minus.tensions) / (2 * h)
            err_l = np.abs(fd_l - analytic_l).max() / np.abs(fd_l).max()
            err_t = np.abs(fd_t - analytic_t).max() / np.abs(fd_t).max()
            worst[name] = max(worst.get(name, 0.0), err_l, err_t)
            assert err_l < 1e-5 and err_t < 1e-5, (name, e, err_l, err_t)
    print(f"\n{robot_name}: largest relative difference analytic vs central differences: "
          + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))

