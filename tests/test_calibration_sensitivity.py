"""The exact Jacobian of relaxed edge lengths and tensions against central finite differences
of the solver itself (an independent computation: relaxations, no linear algebra)."""

import numpy as np
import pytest
from conftest import note

from tenslab.calibration.fit import Stance
from tenslab.calibration.schedule import build_schedule
from tenslab.calibration.sensitivity import sensitivities
from tenslab.relax import relax
from tenslab.relax.options import SolverOptions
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



def test_standing_sensitivities_match_central_differences():
    """Standing on the floor under its weight (the fit's `standing` scene): the implicit
    derivative with the touching nodes held on the floor against central differences of the
    standing solve, every rest and ln k parameter in one batched relax call; and how wrong
    the free-floating derivative would be on the same shapes."""
    robot = load_robot("six-rod")
    rng = np.random.default_rng(3)
    d = build_schedule(robot, n_random=3).d[[0, 2, -4]]  # neutral, one edge pulled, random
    n_edge, h = robot.n_edges, 1e-6
    k = robot.k_eff * (1 + rng.uniform(-0.05, 0.05, n_edge))
    l0 = robot.l0_sum + rng.uniform(-0.003, 0.003, n_edge)
    stance = Stance("standing", (next(iter(robot.polygons.values()))[0],) * len(d))
    options = SolverOptions(tol=TOL, max_iter=500_000)
    base = stance.relax(robot, d, options=options, k_eff=k, l0_sum=l0)
    contact = stance.contact(base.positions)
    assert base.converged.all() and (contact.sum(axis=1) == 3).all()
    analytic = np.concatenate(sensitivities(robot, base.positions, k, d + l0, stance.load(robot), contact)[:2], -1)
    free = np.concatenate(sensitivities(robot, base.positions, k, d + l0)[:2], -1)
    # samples [parameter, sign, pose]: rest parameters first, then ln k
    rest = np.tile(l0, (2 * n_edge, 2, len(d), 1))
    stiff = np.tile(k, (2 * n_edge, 2, len(d), 1))
    for p in range(n_edge):
        rest[p, :, :, p] += np.array([h, -h])[:, None]
        stiff[n_edge + p, :, :, p] *= np.exp(np.array([h, -h]))[:, None]
    many = relax(robot, np.tile(d, (4 * n_edge, 1)), np.tile(base.positions, (4 * n_edge, 1, 1)), options=options,
                 scene=stance.scene(robot), k_eff=stiff.reshape(-1, n_edge), l0_sum=rest.reshape(-1, n_edge))
    assert many.converged.all()
    lengths = many.lengths.reshape(2 * n_edge, 2, len(d), n_edge)
    central = ((lengths[:, 0] - lengths[:, 1]) / (2 * h)).transpose(1, 2, 0)  # [pose, edge, parameter]
    scale = np.abs(central).max()
    err_rest = np.abs(central - analytic)[..., :n_edge].max() / scale
    err_logk = np.abs(central - analytic)[..., n_edge:].max() / scale
    err_free = np.abs(central - free).max() / scale
    note(f"standing six-rod: largest relative difference analytic vs central differences: rest {err_rest:.1e}, "
         f"ln k {err_logk:.1e}; the free-floating derivative on the same shapes: {err_free:.1e}")
    assert err_rest < 1e-5 and err_logk < 1e-5
    assert err_free > 1e-2  # the floor matters: without it the derivative is wrong by percents
