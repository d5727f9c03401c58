"""Motion primitives: chains of mapped policies, each step landing on the base type."""

import pytest

from tenslab.errors import TenslabError
from tenslab.policies import load_policy
from tenslab.policies.greedy import greedy
from tenslab.policies.primitives import primitive
from tenslab.policies.replay import replay
from tenslab.robots import load_robot


def rests(result):
    return [frozenset(s.rest) for s in result.steps]


@pytest.fixture(scope="module")
def coc():
    robot = load_robot("six-rod")
    return greedy(robot, "CO", base=[robot.node(v, "fig5") for v in (0, 8, 9)]).policy  # a COC policy


def test_six_rod_forward_zigzags_and_turns_circle(coc):
    forward = primitive([coc], "forward", 4)
    assert forward.complete and [s.direction for s in forward.steps] == ["given", "left", "right", "left"]
    left, right = primitive([coc], "left", 4), primitive([coc], "right", 4)
    # three left (or right) turns on the orthogonal icosahedron bring it back to the start
    assert rests(left)[-1] == frozenset(coc.base) == rests(right)[-1]
    assert len(set(rests(forward))) == 4  # forward never revisits a triangle in 4 steps
    own = replay(coc).value  # the searched policy on its own base
    assert own < 0
    for result in (forward, left, right):
        for step in result.steps:
            (pol, rep), = step.parts
            # a symmetry maps the step onto another base: relaxed there it scores the same
            assert rep.value == pytest.approx(own, abs=1e-9)
            assert rep.landing.step_name(pol.robot) == "COC"


def test_co_then_oc_chain():
    result = primitive([load_policy("table2-mgmc-co"), load_policy("table1-oc")], "right", 3)
    assert result.complete
    for step in result.steps:
        assert [p.step for p, _ in step.parts] == ["CO", "OC"]
        assert all(rep.value < 0 for _, rep in step.parts)


def test_twelve_rod_forward_rolls_straight_round_the_robot():
    result = primitive([load_policy("table4-mgmc-pd"), load_policy("table4-mgmc-dp")], "forward", 4)
    assert result.complete and [s.direction for s in result.steps[1:]] == ["forward"] * 3
    # four PD+DP steps straight on roll once round: back on the start rectangle
    assert rests(result)[-1] == frozenset(load_policy("table4-mgmc-pd").base)
    assert len(set(rests(result))) == 4


def test_stops_when_a_step_rests_on_the_intermediate_polygon():
    result = primitive([load_policy("table2-mgmc-co")], "forward", 3)
    assert not result.complete and "give a second policy" in result.message


def test_unknown_kind():
    with pytest.raises(TenslabError, match="unknown motion primitive"):
        primitive([load_policy("table2-mgmc-co")], "backward")
