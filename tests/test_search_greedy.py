"""Greedy search, compared with the paper's Table 1 (the shipped table1-*.toml policies)."""

import numpy as np
import pytest

from tenslab.policies import load_policy
from tenslab.policies.greedy import greedy
from tenslab.policies.replay import replay
from tenslab.policies.symmetry import edge_permutation, symmetries
from tenslab.robots import load_robot


def nodes(robot, labels, numbering):
    return None if labels is None else [robot.node(v, numbering) for v in labels]


def run(name, step, base, axis=None, numbering=None, **kw):
    robot = load_robot(name)
    return greedy(robot, step, base=nodes(robot, base, numbering), axis=nodes(robot, axis, numbering), **kw)


def replay_without(policy, edge):
    """The policy with one actuated edge put back to the neutral, replayed."""
    import dataclasses
    d = policy.d.copy()
    e = policy.robot.parse_edge(edge, policy.numbering) if isinstance(edge, str) else edge
    d[e] = policy.neutral_d[e]
    return replay(dataclasses.replace(policy, d=d))


def edge_set(policy):
    return set(policy.actuated_edges())


@pytest.mark.parametrize("name, step, base, axis, numbering", [
    ("six-rod", "CO", (0, 8, 9), None, "fig5"),
    ("six-rod", "OC", (8, 9, 11), None, "fig5"),
    ("six-rod", "OO", (8, 9, 11), None, "fig5"),
    ("twelve-rod", "PD", (2, 4, 6, 8), (2, 8), None),
    ("twelve-rod", "DP", (2, 8, 21, 23), (2, 8), None),
])
def test_greedy_finds_a_tipping_policy(name, step, base, axis, numbering):
    result = run(name, step, base, axis, numbering)
    assert result.found and result.value <= 0 and result.search_value <= 0
    assert 1 < result.evaluations_one_by_one <= result.evaluations == result.space.relaxations
    assert result.non_converged == 0
    assert replay(result.policy).value == pytest.approx(result.value, abs=1e-12)
    pol = result.policy
    assert np.all((pol.d == pol.robot.d_min) | (pol.d == pol.robot.d_max))  # binary actuation
    if name == "twelve-rod":
        mirror = pol.robot.mirror_edges()
        np.testing.assert_array_equal(pol.d, pol.d[mirror])


@pytest.mark.parametrize("table", ["table1-oc", "table1-pd", "table1-dp"])
def test_greedy_reproduces_table1(table):
    paper = load_policy(table)
    result = run(paper.robot.name, paper.step, [paper.robot.label(v) for v in paper.base],
                 [paper.robot.label(v) for v in paper.axis] if paper.robot.name == "twelve-rod" else None)
    assert edge_set(result.policy) == edge_set(paper)
    assert frozenset(result.policy.landing) == frozenset(paper.landing)


def test_greedy_co_is_table1_co_up_to_symmetry():
    # Our CO search from Table 1's base (0, 8, 9) actuates the image of Table 1's CO edges
    # under a symmetry of the robot; Table 1's own edges tip from (6, 5, 3) in this model
    # (test_stepping.py). Same heuristic, same energy.
    result = run("six-rod", "CO", (0, 8, 9), numbering="fig5")
    paper = load_policy("table1-co")
    robot = paper.robot
    images = [{int(edge_permutation(robot, g)[e]) for e in edge_set(paper)} for g in symmetries(robot)]
    assert edge_set(result.policy) in images
    assert result.value == pytest.approx(replay(paper).heuristic_min.value[0], abs=1e-9)


def test_greedy_oo_shares_most_of_table1_oo():
    # Table 1's OO set tips in this model too, but the best-first path, with the model's
    # slightly different numbers, reaches another set first: one sharing most of Table 1's
    # edges, an OO step like it, no larger than Table 1's plus the few the path adds.
    result = run("six-rod", "OO", (8, 9, 11), numbering="fig5")
    paper = load_policy("table1-oo")
    ours, theirs = edge_set(result.policy), edge_set(paper)
    assert len(ours & theirs) > len(theirs) / 2
    assert replay(paper).value < 0 and result.value < 0
    found = replay(result.policy)
    # its first roll is Table 1's kind of step, open onto open (it may roll on: "OOC")
    assert found.landing.step_name(paper.robot).startswith("OO") and replay(paper).landing.step_name(paper.robot) == "OO"
    # best-first stops at the first set that tips: the set it expanded last (one edge fewer) did not
    assert any(replay_without(result.policy, e).value > 0 for e in ours)


def test_counts_one_by_one_against_batched():
    result = run("six-rod", "OC", (8, 9, 11), numbering="fig5")
    # root + 24 children; the second expansion has 23 children and stops at the first <= 0
    assert result.expansions == 2 and result.evaluations == 1 + 24 + 23
    assert result.evaluations_one_by_one < result.evaluations


def test_warm_and_cold_starts_agree_on_a_taut_robot():
    warm = run("six-rod", "OC", (8, 9, 11), numbering="fig5")
    cold = run("six-rod", "OC", (8, 9, 11), numbering="fig5", warm_start=False)
    assert edge_set(warm.policy) == edge_set(cold.policy)
    assert warm.value == pytest.approx(cold.value, abs=1e-8)


def test_budget_exhausted_is_not_found():
    result = run("six-rod", "OO", (8, 9, 11), numbering="fig5", max_evaluations=30)
    assert not result.found and result.value > 0
