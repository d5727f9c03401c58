"""The MuJoCo plant against the solver: the same statics from an independent engine."""

import dataclasses

import numpy as np
import pytest

from tenslab.errors import TenslabError
from tenslab.physics import Plant, PlantOptions
from tenslab.physics.statics import rest_shape, statics_options
from tenslab.policies import load_policy
from tenslab.relax import relax
from tenslab.relax.scene import Scene, place_on

# taut ranges: the twelve-rod's equilibrium is unique with strings up to 12 cm (PAPER.md)
RANGES = {"six-rod": (0.20, 0.30), "twelve-rod": (0.08, 0.12)}


@pytest.mark.parametrize("name", ["six-rod", "twelve-rod"])
def test_zero_gravity_rest_lengths_equal_the_solvers(name, six, twelve):
    """Zero gravity, no floor, no rod contact: the plant's damped rest edge lengths are the
    DR's within 1e-6 m on 20 random actuations (both from the robot's initial geometry)."""
    robot = {"six-rod": six, "twelve-rod": twelve}[name]
    d = np.random.default_rng(12).uniform(*RANGES[name], size=(20, robot.n_edges))
    dr = relax(robot, d, tol=1e-9, max_iter=500_000)
    assert dr.converged.all() and all(r.unique for r in dr)
    worst = 0.0
    for i in range(len(d)):
        plant = rest_shape(robot, d[i], tol=1e-7)[0]
        assert plant.converged, plant.message
        worst = max(worst, float(np.abs(plant.lengths - dr.lengths[i]).max()))
    print(f"{name}: largest |plant - DR| edge length over 20 actuations {worst:.2e} m")
    assert worst < 1e-6


def _align_horizontally(x, ref):
    """x moved by the rotation about z and horizontal shift that best fit ref (a frictionless
    floor leaves both free)."""
    a, b = x[:, :2] - x[:, :2].mean(0), ref[:, :2] - ref[:, :2].mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    out = x.copy()
    out[:, :2] = a @ (u @ vt) + ref[:, :2].mean(0)
    return out


@pytest.mark.parametrize("policy", ["table2-mgmc-co", "table4-mgmc-pd"])
def test_standing_on_a_frictionless_floor_equals_the_standing_solve(policy):
    """Gravity, frictionless floor, actuation held, no rod contact: the plant's rest shape is
    the `standing` solve's within 1e-4 m (nodes stand a rod radius above the floor)."""
    pol = load_policy(policy)
    robot = pol.robot
    free = relax(robot, pol.d, pol.start_positions, tol=1e-9, max_iter=500_000)[0]
    start = place_on(free.positions, pol.base)
    standing = relax(robot, pol.d, start, scene=Scene(gravity=True, ground=True), tol=1e-9, max_iter=500_000)[0]
    assert standing.converged
    lift = np.array([0.0, 0.0, robot.rod_radius])
    plant = rest_shape(robot, pol.d, start + lift, statics_options(robot, gravity=True, floor=True), tol=1e-7)[0]
    assert plant.converged, plant.message
    gap = np.abs(_align_horizontally(plant.positions - lift, standing.positions) - standing.positions).max()
    print(f"{policy}: largest |plant - standing| node position {gap:.2e} m")
    assert gap < 1e-4


def test_the_plant_never_starts_from_rods_that_intersect(twelve):
    with pytest.raises(TenslabError, match="overlap by .* mm at the start"):
        Plant(twelve, twelve.d_neutral, PlantOptions(), twelve.geometries["regular"])
    Plant(twelve, twelve.d_neutral, PlantOptions(), twelve.geometries["initial"])  # apart: fine


@pytest.mark.parametrize("kwargs, message", [
    ({"friction": -0.1}, "friction must be >= 0, got -0.1"),
    ({"timestep": 0.0}, "time step must be > 0 s, got 0.0"),
    ({"integrator": "leapfrog"}, "integrator 'leapfrog' is not one of"),
])
def test_bad_plant_options_name_the_value(kwargs, message):
    with pytest.raises(TenslabError, match=message):
        PlantOptions(**kwargs)


def test_tendons_are_tension_only_and_carry_each_springs_k_and_l0(six):
    """One edge with two different cords: MuJoCo's own spring force on every rod equals the sum
    of k_eff max(L - rest, 0) pulls along the edges at its ends (eq 9, that edge's springs),
    and is zero when every edge is slack."""
    k = six.spring_k.copy()
    k[3] = [2000.0, 1000.0]
    robot = six.with_springs(spring_k=k)
    rng = np.random.default_rng(3)
    for d in (rng.uniform(0.2, 0.3, robot.n_edges), np.full(robot.n_edges, 0.5)):  # taut; slack
        plant = Plant(robot, d, statics_options(robot))
        x, stretch = plant.positions, plant.lengths - robot.rest_lengths(d)
        tension = np.where(stretch > 0, robot.k_eff * stretch, 0.0)
        force = np.zeros((robot.n_nodes, 3))
        for (i, j), t in zip(robot.edges, tension):
            pull = t * (x[j] - x[i]) / np.linalg.norm(x[j] - x[i])
            force[i] += pull
            force[j] -= pull
        per_rod = force[robot.rods[:, 0]] + force[robot.rods[:, 1]]
        mujoco_force = plant.data.qfrc_spring.reshape(-1, 6)[:, :3]  # free joints: world-frame force
        assert np.allclose(mujoco_force, per_rod, atol=1e-9)
    assert robot.k_eff[3] == pytest.approx(1 / (1 / 2000 + 1 / 1000)) and np.all(mujoco_force == 0.0)


def test_a_payload_at_the_centre_adds_its_weight_on_the_floor(six):
    """A 1 kg payload hung from every node: standing at rest, the floor carries robot + payload."""
    import mujoco
    pol = load_policy("table2-mgmc-co")
    lift = np.array([0.0, 0.0, six.rod_radius])
    start = place_on(six.initial_positions, pol.base) + lift
    for payload in (0.0, 1.0):
        standing = Plant(six, six.d_neutral, statics_options(six, gravity=True, floor=True, payload_kg=payload), start)
        assert standing.settle(20.0, force_tol=1e-4)
        force, normal = np.zeros(6), 0.0
        for c in range(standing.data.ncon):
            mujoco.mj_contactForce(standing.model, standing.data, c, force)
            normal += force[0]  # the contact frame's first axis is the normal
        assert normal == pytest.approx((six.total_mass + payload) * 9.81, rel=1e-3)


def test_a_plant_that_blows_up_is_an_error_not_a_shape(six):
    """MuJoCo resets a state that went unstable and carries on; the plant says so instead.
    RK4 is explicit in the rods' drag (a rod's spin about its own axis has tiny inertia)."""
    with pytest.raises(TenslabError, match="became unstable by t = .* s \\(RK4 at 0.0005 s"):
        rest_shape(six, six.d_min, options=statics_options(six, integrator="RK4", timestep=0.5e-3))


@pytest.mark.parametrize("after_boot", ["rocking", "damped"])
def test_friction_and_the_frictionless_standing_solve(six, after_boot):
    """The calibration's standing fit assumes a frictionless floor; the plant twin's has
    friction 0.8. Calibration poses are ramped in one after another (4 cm/s) with the robot
    standing on its base, held 3 s, as the plant twin does: set down with drag, then only the
    tendons' damping ("rocking"): it rocks after each move and its feet slide to where the
    floor only pushes up, so its edge lengths stay within 0.3 mm of the frictionless standing
    solve (the sensors' noise is 1 mm). With the drag left on ("damped": moved
    quasi-statically) the feet stick and hold the base's spread: millimetres off. The
    free-floating solve is a centimetre off either way."""
    from tenslab.calibration.schedule import build_schedule
    from tenslab.physics.rolling import plant_neutral
    robot = six
    sched = build_schedule(robot, n_random=2, n_holdout_random=0, holdout_policies=())
    poses = sched.d[[0, 1, -1]]  # neutral, an edge pulled, a random pose
    base = robot.polygons[next(iter(robot.polygons))][0]
    start = place_on(plant_neutral(robot, robot.d_neutral, None), base) + [0.0, 0.0, robot.rod_radius + 1e-4]
    options = statics_options(robot, gravity=True, floor=True, rod_contact=True)
    plant = Plant(robot, robot.d_neutral, dataclasses.replace(options, friction=0.8), start)
    assert plant.settle(10.0, force_tol=1e-3, speed_tol=1e-4)  # as the plant twin at power-on
    if after_boot == "rocking":
        plant.model.dof_damping[:] = 0.0
    worst, worst_free, previous = 0.0, 0.0, robot.d_neutral
    for d in poses:
        steps = max(1, int(np.abs(d - previous).max() / 0.04 / 0.01))
        for share in np.arange(1, steps + 1) / steps:
            plant.set_actuation(previous + share * (d - previous))
            plant.step(0.01)
        plant.step(3.0)
        previous = d
        x = plant.positions - [0.0, 0.0, robot.rod_radius]
        standing = relax(robot, d, x, scene=Scene(gravity=True, ground=True), tol=1e-9, max_iter=500_000)[0]
        free = relax(robot, d, x, tol=1e-9, max_iter=500_000)[0]
        assert standing.converged and free.converged
        worst = max(worst, float(np.abs(standing.lengths - plant.lengths).max()))
        worst_free = max(worst_free, float(np.abs(free.lengths - plant.lengths).max()))
    print(f"friction 0.8, {after_boot}: largest |plant - frictionless standing solve| edge length "
          f"{worst * 1e3:.3f} mm (free-floating solve: {worst_free * 1e3:.1f} mm) over {len(poses)} poses")
    assert worst_free > 5e-3
    assert worst < 3e-4 if after_boot == "rocking" else worst > 1e-3
