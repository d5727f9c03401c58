"""The DR solver against the paper's Table 3, geometry, and the independent reference solver."""

import numpy as np
import pytest
from conftest import paper_csv
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tenslab.policies import load_policy
from tenslab.relax import relax, stable_time_step
from tenslab.relax.literal import relax_literal
from tenslab.relax.options import SolverOptions
from tenslab.relax.reference import relax_reference


def test_table2_policy_reproduces_table3_simulated_lengths():
    """Acceptance: within 0.2 cm on every edge, rms within 0.1 cm (paper prints 0.1 cm)."""
    policy = load_policy("table2-mgmc-co")
    robot = policy.robot
    result = relax(robot, policy.d)[0]
    assert result.converged, result.message
    err_cm = np.array([result.lengths[robot.parse_edge(row["edge"])] * 100 - float(row["simulated_cm"])
                       for row in paper_csv("table3_edge_lengths.csv")])
    print(f"Table 3: max |predicted - paper| {np.abs(err_cm).max():.3f} cm, rms {np.sqrt(np.mean(err_cm ** 2)):.3f} cm")
    assert np.abs(err_cm).max() < 0.2
    assert np.sqrt(np.mean(err_cm ** 2)) < 0.1


def test_neutral_six_rod_has_equal_edges(six):
    result = relax(six, six.d_neutral)[0]
    assert result.converged
    np.testing.assert_allclose(result.lengths, six.rod_length * np.sqrt(6) / 4, atol=1e-6)


def test_neutral_twelve_rod_12cm_matches_derived_geometry(twelve):
    """The 12 cm equilibrium of topology-twelve-rod.json: face edges 0.180851 m, triangle edges 0.190317 m."""
    result = relax(twelve, np.full(twelve.n_edges, 0.12))[0]
    assert result.converged
    face = [twelve.parse_edge(n) for n in ("1-3", "2-4", "9-11")]
    tri = [twelve.parse_edge(n) for n in ("3-18", "4-24", "1-9")]
    np.testing.assert_allclose(result.lengths[face], 0.180851, atol=2e-6)
    np.testing.assert_allclose(result.lengths[tri], 0.190317, atol=2e-6)


@pytest.mark.parametrize("name, seed", [("six-rod", 1), ("six-rod", 2), ("twelve-rod", 3), ("twelve-rod", 4)])
def test_random_actuation_agrees_with_reference_solver(name, seed, request):
    robot = request.getfixturevalue({"six-rod": "six", "twelve-rod": "twelve"}[name])
    rng = np.random.default_rng(seed)
    d = rng.uniform(robot.d_min, robot.d_max, (3, robot.n_edges))
    batch = relax(robot, d, tol=1e-9)
    for i in range(len(d)):
        result = batch[i]
        assert result.converged, result.message
        assert result.residual < 1e-9
        assert result.rod_error < 1e-9
        ref = relax_reference(robot, d[i])
        assert ref.converged, ref.message
        assert np.max(np.abs(result.lengths - ref.lengths)) < 1e-6


def test_default_tolerance_residual_and_rod_error(six, twelve):
    for robot in (six, twelve):
        d = np.random.default_rng(7).uniform(robot.d_min, robot.d_max, (50, robot.n_edges))
        batch = relax(robot, d)
        assert batch.converged.all()
        assert np.all(batch.residual < 1e-6)
        assert np.all(batch.rod_error < 1e-9)


def test_mirror_symmetric_actuation_gives_mirror_symmetric_shape(twelve):
    mirror = twelve.mirror_edges()
    d = twelve.mirror_symmetric(np.random.default_rng(5).uniform(0.08, 0.16, twelve.n_edges))
    assert np.array_equal(d, d[mirror])
    result = relax(twelve, d, tol=1e-9)[0]
    assert result.converged
    np.testing.assert_allclose(result.lengths, result.lengths[mirror], atol=1e-8)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(angles=st.tuples(*[st.floats(-np.pi, np.pi)] * 3), shift=st.tuples(*[st.floats(-2, 2)] * 3))
def test_rigid_motion_of_start_changes_no_edge_length(six, angles, shift):
    from scipy.spatial.transform import Rotation
    rot = Rotation.from_euler("xyz", angles).as_matrix()
    d = load_policy("table2-mgmc-co").d
    moved = six.initial_positions @ rot.T + np.array(shift)
    a, b = relax(six, np.stack([d, d]), np.stack([six.initial_positions, moved]), tol=1e-9)
    assert a.converged and b.converged
    np.testing.assert_allclose(a.lengths, b.lengths, atol=1e-8)


def test_slack_twelve_rod_is_flagged_not_unique(twelve):
    result = relax(twelve, np.full(twelve.n_edges, 0.16), twelve.geometries["regular"])[0]
    assert result.n_slack == twelve.n_edges
    assert not result.unique
    assert "not unique" in result.message
    taut = relax(twelve, np.full(twelve.n_edges, 0.12))[0]
    assert taut.n_slack == 0 and taut.unique


def test_time_step_beyond_the_stability_bound_is_reported_diverged(six):
    d = load_policy("table2-mgmc-co").d
    bound = float(stable_time_step(six))
    ok = relax(six, d, dt=0.99 * bound)[0]
    assert ok.converged, ok.message
    bad = relax(six, d, dt=3.0 * bound, max_iter=5000)[0]
    assert not bad.converged
    assert bad.status in ("diverged", "not_finite") and "diverged" in bad.message
    assert np.all(np.isfinite(bad.positions))
    np.testing.assert_array_equal(bad.positions, six.initial_positions)  # the start, not a blown-up shape


def test_iteration_budget_is_reported(six):
    result = relax(six, load_policy("table2-mgmc-co").d, max_iter=10)[0]
    assert not result.converged and result.status == "max_iter"
    assert "iteration budget of 10" in result.message


def test_literal_eq13_drifts_and_projection_fixes_it(six):
    """The issue's claim, measured: eq 13 alone lets rods drift by millimetres and moves the
    equilibrium; projecting the rods back after every step keeps them exact."""
    d = load_policy("table2-mgmc-co").d
    ref = relax_reference(six, d)
    literal = relax_literal(six, d, project_rods=False)
    projected = relax_literal(six, d, project_rods=True)
    drift, shape_err = literal.rod_error, np.max(np.abs(literal.lengths - ref.lengths))
    print(f"literal eq 13: rod drift {drift * 1000:.1f} mm, edge error {shape_err * 1000:.1f} mm; "
          f"with projection: edge error {np.max(np.abs(projected.lengths - ref.lengths)):.1e} m")
    assert drift > 1e-3 and shape_err > 1e-3
    assert projected.rod_error < 1e-12
    assert np.max(np.abs(projected.lengths - ref.lengths)) < 1e-6


# docs/paper.md "The robots": spring k and l0, and how many springs in series an edge has
PAPER_SPRINGS = {"six-rod": (1193.0, 0.038, 2), "twelve-rod": (770.6, 0.038, 1)}


def test_spring_lengths_and_tensions_follow_eqs_9_10_11(six, twelve):
    """From the relaxed node positions alone and the paper's numbers (not the robot file's or
    the solver's formulas): each spring's length (eq 10, 11), its tension (eq 9), and the
    equilibrium they must make: on each rod the cable forces at its two ends cancel along it."""
    for robot in (six, twelve):
        k, l0, n = PAPER_SPRINGS[robot.name]
        d = np.random.default_rng(3).uniform(robot.d_min, robot.d_max, robot.n_edges)
        r = relax(robot, d, options=SolverOptions.preset("precise"))[0]
        x = r.positions
        i, j = robot.edges[:, 0], robot.edges[:, 1]
        span = np.linalg.norm(x[j] - x[i], axis=1)
        np.testing.assert_allclose(r.lengths, span, rtol=0, atol=1e-12)
        spring = (span - d) / 2 if n == 2 else span - d  # eq 10: two cords; eq 11: one spring
        np.testing.assert_allclose(r.spring_lengths, spring, rtol=0, atol=1e-12)
        tension = np.where(spring > l0, k * (spring - l0), 0.0)  # eq 9, slack below l0
        np.testing.assert_allclose(r.tensions, tension, rtol=1e-9, atol=1e-9)
        assert (tension > 0).sum() > robot.n_edges // 2  # a taut shape: the check has forces to check
        force = np.zeros_like(x)
        unit = (x[j] - x[i]) / span[:, None]
        np.add.at(force, i, tension[:, None] * unit)
        np.add.at(force, j, -tension[:, None] * unit)
        a, b = robot.rods[:, 0], robot.rods[:, 1]
        axis = (x[b] - x[a]) / np.linalg.norm(x[b] - x[a], axis=1)[:, None]
        # a massless rod only pushes along itself: its two ends' cable forces are opposite and axial
        np.testing.assert_allclose(force[a] + force[b], 0.0, atol=1e-5)
        np.testing.assert_allclose(np.cross(force[a], axis), 0.0, atol=1e-5)


def test_energy_conventions(six):
    policy = load_policy("table2-mgmc-co")
    r = relax(six, policy.d)[0]
    l_cord = r.spring_lengths
    per_cord = 0.5 * 1193.0 * np.maximum(l_cord - 0.038, 0) ** 2
    assert r.energy_springs == pytest.approx(2 * per_cord.sum(), rel=1e-12)  # two cords an edge
    assert r.energy_paper_edge == pytest.approx(np.sum(0.5 * 1193.0 * (r.lengths - 0.038) ** 2), rel=1e-12)
    neutral = relax(six, six.d_neutral)[0]
    assert r.energy_springs > neutral.energy_springs  # actuating stores energy


def test_select_keeps_per_robot_arrays(six):
    """A batch of 6 samples on the six-rod (6 rods): select must not slice the rod lengths."""
    d = np.random.default_rng(8).uniform(six.d_min, six.d_max, (6, six.n_edges))
    batch = relax(six, d)
    one = batch.select(4)
    assert len(one) == 1 and one.rod_lengths.shape == (6,)
    np.testing.assert_array_equal(one.lengths[0], batch.lengths[4])
    assert one[0].message == batch[4].message


def test_parallel_and_serial_batches_are_cached_apart():
    """relax_many must load the parallel build. When the serial and the parallel batch were
    one function compiled twice, they shared one numba disk-cache index, so each process ran
    whichever build had been cached last: measured, batches ran at serial speed (31 us a
    sample instead of 16 on this machine's 2 cores)."""
    from tenslab.relax import kernel
    assert kernel.relax_many.targetoptions.get("parallel") is True
    assert not kernel.relax_serial.targetoptions.get("parallel")
    assert kernel.relax_many._cache._cache_file._index_name != kernel.relax_serial._cache._cache_file._index_name


def test_inputs_of_every_layout_run_one_build_of_the_kernel(six, twelve):
    """relax hands the kernel writable C-contiguous arrays whatever the caller passes: numba
    compiles (and caches) another build for each other array type. A per-edge k_eff broadcast
    to [1, E] used to reach it as a read-only view: a second compile, seconds on a fresh install."""
    from tenslab.relax import Scene, kernel
    d = np.asarray(six.d_neutral).copy()
    d.flags.writeable = False
    x0 = np.asarray(six.initial_positions).copy()
    x0.flags.writeable = False
    wide = np.repeat(np.random.default_rng(3).uniform(six.d_min, six.d_max, (3, six.n_edges)), 2, axis=1)[:, ::2]
    calls = [lambda: relax(six, d), lambda: relax(six, d, x0), lambda: relax(six, wide),
             lambda: relax(six, np.asfortranarray(wide), k_eff=np.asarray(six.k_eff) * 1.1),
             lambda: relax(six, d, k_eff=2.0 * six.k_eff, l0_sum=six.l0_sum + 0.01, rod_length=six.rod_length),
             lambda: relax(six, d, dt=1e-4, max_iter=50),
             lambda: relax(twelve, twelve.d_neutral, scene=Scene(mirror_half=True))]
    for call in calls:
        assert call().status.shape[0] >= 1
    assert relax(six, np.empty((0, six.n_edges))).lengths.shape == (0, six.n_edges)  # an empty batch too
    builds = {tuple(map(str, sig)) for sig in kernel.relax_serial.signatures}
    assert len(builds) == 1, builds
    assert all("readonly" not in t and ", A)" not in t for t in next(iter(builds)))


@pytest.mark.parametrize("name, half", [("six-rod", False), ("twelve-rod", False), ("twelve-rod", True)])
def test_lane_batch_equals_one_sample_at_a_time(name, half, request):
    """The lane-parallel batch (kernel.relax_lanes, used from PARALLEL_FROM samples on) runs
    the per-sample kernel's scheme step for step: same status, iterations and resets, shapes
    within 1e-9 m, on a batch that does not fill its last chunk. One sample is diverged by a
    time step beyond the stability bound and one stops on its iteration budget."""
    from tenslab.relax import kernel
    from tenslab.relax.scene import Scene
    robot = request.getfixturevalue({"six-rod": "six", "twelve-rod": "twelve"}[name])
    n = kernel.LANES + 7
    d = np.random.default_rng(13).uniform(robot.d_min, robot.d_max, (n, robot.n_edges))
    scene = Scene(mirror_half=half)
    if half:
        d = robot.mirror_symmetric(d)
    dt = 0.9 * stable_time_step(robot)
    dt = np.full(n, dt)
    dt[3] *= 3.0  # diverges
    batch = relax(robot, d, dt=dt, scene=scene, max_iter=400)
    assert n >= kernel.PARALLEL_FROM
    singles = [relax(robot, d[i], dt=dt[i], scene=scene, max_iter=400) for i in range(n)]
    status = np.array([s.status[0] for s in singles])
    assert (status == 0).sum() > n // 2  # most converge
    assert status[3] >= 2
    np.testing.assert_array_equal(batch.status, status)
    np.testing.assert_array_equal(batch.iterations, [s.iterations[0] for s in singles])
    np.testing.assert_array_equal(batch.resets, [s.resets[0] for s in singles])
    assert np.max(np.abs(batch.positions - np.array([s.positions[0] for s in singles]))) < 1e-9
    np.testing.assert_allclose(batch.residual, [s.residual[0] for s in singles], rtol=1e-6, atol=1e-12)


def test_lane_batch_budget_and_gravity_match_one_sample_at_a_time(six):
    """Stopping on max_iter and a constant load (gravity without ground: the robot falls)."""
    from tenslab.relax import kernel
    from tenslab.relax.scene import Scene
    n = kernel.PARALLEL_FROM + 3
    d = np.random.default_rng(14).uniform(six.d_min, six.d_max, (n, six.n_edges))
    for scene, max_iter in ((Scene(), 30), (Scene(gravity=True), 5000)):
        batch = relax(six, d, max_iter=max_iter, scene=scene)
        singles = [relax(six, d[i], max_iter=max_iter, scene=scene) for i in range(n)]
        np.testing.assert_array_equal(batch.status, [s.status[0] for s in singles])
        np.testing.assert_array_equal(batch.iterations, [s.iterations[0] for s in singles])
        assert np.max(np.abs(batch.positions - np.array([s.positions[0] for s in singles]))) < 1e-9
    assert (relax(six, d, max_iter=30).status == kernel.MAX_ITER).all()
