"""Rods that touch (issue 21 item 3): rod-rod contact as a solver scene term (capsules of the robot
file's rod radius), batched, off by default; `tenslab relax --rod-contact --json` reports the
closest rods surface to surface; against the MuJoCo plant's own rod contact."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from tenslab.cli import main
from tenslab.errors import TenslabError
from tenslab.policies import load_policy
from tenslab.relax import relax
from tenslab.relax.scene import Scene, closest_rod_gap, rod_gaps, rod_pairs

OVERLAP_TOL_M = 1e-4  # the penalty contact's stated tolerance: rods overlap by at most 0.1 mm (measured: 0.05 mm)


def run(*args):
    return CliRunner().invoke(main, list(args))


def test_relax_with_rod_contact_keeps_the_twelve_rods_rods_apart_and_without_they_pass_through():
    on = json.loads(run("relax", "--policy", "table4-mgmc-pd", "--rod-contact", "--json").output)
    off = json.loads(run("relax", "--policy", "table4-mgmc-pd", "--no-rod-contact", "--json").output)
    assert on["rod_contact"] is True and on["solver"]["converged"]
    assert on["closest_rod_gap_m"] >= -OVERLAP_TOL_M
    assert off["rod_contact"] is False and off["closest_rod_gap_m"] < -0.015  # ~2 cm through each other
    assert len(on["closest_rods"]) == 2 and all(len(r) == 2 for r in on["closest_rods"])
    plain = json.loads(run("relax", "--policy", "table4-mgmc-pd", "--json").output)
    assert plain["rod_contact"] is True  # without either flag: the twelve-rod needs it
    assert plain["closest_rod_gap_m"] == pytest.approx(on["closest_rod_gap_m"], abs=1e-12)
    six = json.loads(run("relax", "--policy", "table2-mgmc-co", "--json").output)
    assert six["rod_contact"] is False and six["closest_rod_gap_m"] > 0.05  # the six-rod's rods stay apart


def test_the_twelve_rod_needs_rod_contact_and_the_six_rod_does_not():
    from tenslab.robots import load_robot
    from tenslab.relax.scene import FORM_FINDING, needs_rod_contact, with_rod_contact
    six, twelve = load_robot("six-rod"), load_robot("twelve-rod")
    assert needs_rod_contact(twelve) and not needs_rod_contact(six)
    assert with_rod_contact(FORM_FINDING, twelve).rod_contact
    assert not with_rod_contact(FORM_FINDING, twelve, False).rod_contact
    assert not with_rod_contact(Scene(mirror_half=True), twelve).rod_contact  # the half-model has none


def test_the_six_rods_shape_is_the_same_with_rod_contact():
    """Its closest rods are 92 mm apart (Table 2): the term is zero everywhere, only slower."""
    pol = load_policy("table2-mgmc-co")
    off = relax(pol.robot, pol.d, pol.start_positions, tol=1e-9)
    on = relax(pol.robot, pol.d, pol.start_positions, tol=1e-9, scene=Scene(rod_contact=True))
    assert on.converged.all()
    np.testing.assert_allclose(on.lengths, off.lengths, atol=1e-8)
    assert closest_rod_gap(pol.robot, on.positions[0])[0] == pytest.approx(0.0921, abs=1e-3)


def test_a_batch_with_rod_contact_is_the_same_as_its_samples_one_at_a_time():
    """64 samples run one per thread (relax_contact_many), fewer on one core: same shapes."""
    pol = load_policy("table4-mgmc-pd")
    robot = pol.robot
    rng = np.random.default_rng(3)
    d = np.clip(pol.d + rng.normal(0.0, 0.004, (64, robot.n_edges)), robot.d_min, robot.d_max)
    batch = relax(robot, d, pol.start_positions, scene=Scene(rod_contact=True))
    assert batch.converged.all()
    gaps = rod_gaps(robot, batch.positions)
    assert gaps.shape == (64, len(rod_pairs(robot))) and gaps.min() >= -OVERLAP_TOL_M
    for i in (0, 17, 63):
        one = relax(robot, d[i], pol.start_positions, scene=Scene(rod_contact=True))
        assert one.iterations[0] == batch.iterations[i]
        np.testing.assert_allclose(one.positions[0], batch.positions[i], atol=1e-9)


def test_the_solvers_rod_contact_agrees_with_the_plants():
    """The MuJoCo plant (capsules, its own contact) at rest in zero gravity: the twelve-rod's Table 4
    PD shape. Without rod contact the solver is 31 mm off on an edge; with it, 0.03 mm (measured)."""
    from tenslab.physics.statics import rest_shape, statics_options
    pol = load_policy("table4-mgmc-pd")
    robot = pol.robot
    plant = rest_shape(robot, pol.d, pol.start_positions, statics_options(robot, rod_contact=True), tol=1e-4)
    assert plant.converged.all()
    on = relax(robot, pol.d, pol.start_positions, scene=Scene(rod_contact=True))
    off = relax(robot, pol.d, pol.start_positions)
    assert np.abs(on.lengths - plant.lengths).max() < 0.5e-3
    assert np.abs(off.lengths - plant.lengths).max() > 0.02


def test_rod_gaps_are_surface_distances_of_the_rods_axes():
    pol = load_policy("table4-mgmc-pd")
    robot = pol.robot
    x = relax(robot, pol.d, pol.start_positions).positions[0]
    gaps = rod_gaps(robot, x)
    # brute force on a fine grid along both rods
    s = np.linspace(0.0, 1.0, 801)
    for k in (0, 7, len(gaps) - 1):
        r1, r2 = rod_pairs(robot)[k]
        a = x[robot.rods[r1, 0]] + s[:, None] * (x[robot.rods[r1, 1]] - x[robot.rods[r1, 0]])
        b = x[robot.rods[r2, 0]] + s[:, None] * (x[robot.rods[r2, 1]] - x[robot.rods[r2, 0]])
        brute = np.min(np.linalg.norm(a[:, None] - b[None], axis=-1)) - 2 * robot.rod_radius
        assert brute - 1e-5 < gaps[k] <= brute + 1e-12  # the exact minimum is at most the grid's


def test_rod_contact_and_the_half_model_do_not_mix():
    with pytest.raises(TenslabError, match="rod_contact with mirror_half"):
        Scene(rod_contact=True, mirror_half=True)


def test_the_fits_derivatives_with_rod_contact_match_finite_differences():
    """calibration/sensitivity.py's implicit derivatives with the contact penalty's force and curvature
    (closest points moving along) against central differences of the solver's own relaxations: agree
    to 1e-6 (measured 1.3e-8); leaving the contact out is off by more than 1 (the rods' 18 contacts)."""
    from tenslab.calibration.sensitivity import sensitivities
    pol = load_policy("table4-mgmc-pd")
    robot, scene = pol.robot, Scene(rod_contact=True)
    base = relax(robot, pol.d, pol.start_positions, scene=scene, tol=1e-10, max_iter=2_000_000)
    assert base.converged.all() and (rod_gaps(robot, base.positions) < 0).sum() >= 5  # rods pressed together
    rest = (pol.d + robot.l0_sum)[None]
    with_contact = sensitivities(robot, base.positions, robot.k_eff, rest, rod_contact=True)[0]
    without = sensitivities(robot, base.positions, robot.k_eff, rest)[0]
    h = 1e-5
    for e in (5, 40):
        step = np.zeros(robot.n_edges)
        step[e] = h
        plus, minus = (relax(robot, pol.d + sign * step, base.positions, scene=scene, tol=1e-10, max_iter=2_000_000)
                       for sign in (1, -1))
        fd = (plus.lengths[0] - minus.lengths[0]) / (2 * h)
        assert np.abs(fd - with_contact[0, :, e]).max() < 1e-6
        assert np.abs(fd - without[0, :, e]).max() > 1.0


def test_the_twelve_rod_standing_under_its_weight_is_the_plants_with_rod_contact():
    """Gravity and a frictionless floor, on Table 4 PD's base: the solver's standing solve with rod
    contact against the MuJoCo plant's damped rest (capsules, its own contact): within 0.2 mm on
    every edge (measured 0.030 mm); without the solver's rod contact 31 mm off."""
    from tenslab.physics.statics import rest_shape, statics_options
    from tenslab.relax.scene import place_on
    pol = load_policy("table4-mgmc-pd")
    robot = pol.robot
    free = relax(robot, pol.d, robot.initial_positions, scene=Scene(rod_contact=True), tol=1e-9, max_iter=2_000_000)
    start = place_on(free.positions[0], pol.base)
    lift = np.array([0.0, 0.0, robot.rod_radius])  # the plant's nodes are capsule ends: a radius above the floor
    plant = rest_shape(robot, pol.d, start + lift,
                       statics_options(robot, gravity=True, floor=True, rod_contact=True), tol=1e-6)[0]
    assert plant.converged, plant.message
    lengths = {}
    for on in (True, False):
        standing = relax(robot, pol.d, start, scene=Scene(gravity=True, ground=True, rod_contact=on), tol=1e-9,
                         max_iter=2_000_000)[0]
        assert standing.converged
        lengths[on] = np.abs(standing.lengths - plant.lengths).max()
    assert lengths[True] < 2e-4 and lengths[False] > 0.02
