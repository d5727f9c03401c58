"""The symmetry group, and mapping policies to other bases and axes."""

import numpy as np
import pytest
from paper_geometry import gcom_margin

from tenslab.errors import TenslabError
from tenslab.policies import load_policy
from tenslab.policies.heuristic import candidates, evaluate
from tenslab.policies.polygons import polygon_sides
from tenslab.policies.symmetry import edge_permutation, map_policy, symmetries
from tenslab.relax import relax
from tenslab.robots import load_robot


@pytest.mark.parametrize("name, order", [("six-rod", 24), ("twelve-rod", 48)])
def test_group_preserves_rods_cables_and_polygon_types(name, order):
    robot = load_robot(name)
    group = symmetries(robot)
    assert len(group) == order
    np.testing.assert_array_equal(group[0], np.arange(robot.n_nodes))
    assert robot.mirror.tolist() in group.tolist()
    rods = {frozenset(r) for r in robot.rods.tolist()}
    cables = {frozenset(e) for e in robot.edges.tolist()}
    for g in group:
        assert {frozenset(g[r].tolist()) for r in robot.rods} == rods
        assert {frozenset(g[e].tolist()) for e in robot.edges} == cables
        for kind, polys in robot.polygons.items():
            assert all(robot.polygon_type(g[list(p)]) == kind for p in polys)
    # closed under composition: a group
    as_set = {tuple(g) for g in group.tolist()}
    assert all(tuple(g[h]) in as_set for g in group for h in group[:5])


@pytest.mark.parametrize("name", ["six-rod", "twelve-rod"])
def test_only_the_identity_fixes_a_polygon(name):
    robot = load_robot(name)
    for polys in robot.polygons.values():
        for p in polys:
            fixing = [g for g in symmetries(robot) if all(g[v] == v for v in p)]
            assert len(fixing) == 1


@pytest.mark.parametrize("name", ["six-rod", "twelve-rod"])
def test_geometric_shapes_realise_the_group(name):
    # every combinatorial symmetry is a rigid motion of the symmetric neutral shape
    robot = load_robot(name)
    x = robot.geometries["initial" if name == "six-rod" else "regular"]
    a = x - x.mean(axis=0)
    for g in symmetries(robot):
        b = a[g]
        u, _, vt = np.linalg.svd(a.T @ b)
        assert np.abs(a @ (u @ vt) - b).max() < 1e-5


def every_target(policy):
    robot = policy.robot
    kind = robot.polygon_type(policy.base)
    return [(p, side) for p in robot.polygons[kind] for side in polygon_sides(p)]


def across(robot, base, side):
    """The type of the outer polygon on the other side of `side` from `base` (where the robot rolls to)."""
    (kind,) = {k for k, polys in robot.polygons.items() for p in polys
               if set(side) <= set(p) and frozenset(p) != frozenset(base)}
    return kind


@pytest.mark.parametrize("name, mapped_count, refused_count", [
    ("table2-mgmc-co", 24, 0),   # 8 closed triangles x 3 sides, each onto an open triangle
    ("table1-oo", 12, 24),        # 12 open triangles: the side onto an open one, not the two onto closed ones
    ("table4-mgmc-pd", 24, 0),    # 6 perpendicular rectangles x 4 sides, each onto a diagonal rectangle
    ("table4-mgmc-dp", 24, 24),   # 12 diagonal rectangles: 2 sides onto a perpendicular one, 2 onto triangles
])
def test_map_and_back_is_the_original(name, mapped_count, refused_count):
    """Every target is either mapped (and maps back to the original) or refused because it rolls
    onto another type of polygon than the policy's own axis does; the counts are the robots'."""
    pol = load_policy(name)
    robot = pol.robot
    own = across(robot, pol.base, pol.axis)
    mapped, refused = 0, 0
    for base, side in every_target(pol):
        if across(robot, base, side) != own:
            with pytest.raises(TenslabError, match=f"onto an? {across(robot, base, side)}|another|no symmetry"):
                map_policy(pol, base, side)
            refused += 1
            continue
        mapped_policy = map_policy(pol, base, side)
        back = map_policy(mapped_policy, pol.base, pol.axis)
        np.testing.assert_array_equal(back.d, pol.d)
        assert back.axis == pol.axis and frozenset(back.base) == frozenset(pol.base)
        assert frozenset(back.landing) == frozenset(pol.landing)
        mapped += 1
    assert (mapped, refused) == (mapped_count, refused_count)


def test_every_closed_triangle_side_is_reachable():
    pol = load_policy("table2-mgmc-co")
    targets = every_target(pol)
    assert len(targets) == 24
    assert all(map_policy(pol, b, s) is not None for b, s in targets)


def test_mapped_policy_scores_the_same_heuristic():
    pol = load_policy("table2-mgmc-co")
    robot = pol.robot
    mapped = [map_policy(pol, b, s) for b, s in every_target(pol)]
    d = np.stack([pol.d] + [m.d for m in mapped])
    batch = relax(robot, d, pol.start_positions)  # from the symmetric start: the rotated run
    assert batch.converged.all()
    own = [evaluate(batch.positions[i:i + 1], candidates(robot, "CO", p.base, p.axis)).value[0]
           for i, p in enumerate([pol] + mapped)]
    assert np.ptp(own) < 1e-9
    # and it is the heuristic of docs/paper.md, worked out here from the relaxed shape
    assert own[0] == pytest.approx(gcom_margin(batch.positions[0], pol.base, pol.axis), abs=1e-9) and own[0] < 0


def test_edge_permutation_is_a_permutation():
    robot = load_robot("twelve-rod")
    for g in symmetries(robot):
        assert sorted(edge_permutation(robot, g)) == list(range(robot.n_edges))


def test_mapping_onto_another_type_is_refused():
    pol = load_policy("table2-mgmc-co")
    robot = pol.robot
    with pytest.raises(TenslabError, match="onto an open_triangle"):
        map_policy(pol, robot.polygons["open_triangle"][0], robot.polygons["open_triangle"][0][:2])
