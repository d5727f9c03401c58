"""Step prediction: quasi-static tipping from the base to where the shape comes to rest."""

import pytest
from paper_geometry import gcom_margin

from tenslab.policies import load_policy
from tenslab.policies.replay import replay
from tenslab.policies.stepping import predict_landing
from tenslab.relax import relax


def labels(pol, polys, numbering=None):
    return [sorted(pol.robot.label(v, numbering or pol.numbering) for v in p) for p in polys]


@pytest.mark.parametrize("name, sequence, kind", [
    ("table1-oc", [[8, 9, 11], [0, 8, 9]], "OC"),  # Table 1's landing (0, 8, 9)
    ("table1-oo", [[8, 9, 11], [8, 10, 11]], "OO"),  # Table 1's landing (8, 10, 11)
    ("table1-pd", [[2, 4, 6, 8], [2, 8, 21, 23]], "PD"),
    ("table1-dp", [[2, 8, 21, 23], [2, 4, 6, 8]], "DP"),
])
def test_table1_policies_land_where_the_paper_says(name, sequence, kind):
    rep = replay(load_policy(name))
    assert labels(rep.policy, rep.landing.polygons) == sequence
    assert rep.landing.step_name(rep.policy.robot) == kind
    assert rep.landing.margins[0] < 0 <= rep.landing.margins[-1]


def test_table1_co_actuation_is_a_coc_step_from_another_triangle():
    # In this model Table 1's CO edges leave the GCoM 0.26 cm inside the printed base
    # (0, 8, 9); from (6, 5, 3) they tip over (3, 6) and roll through the open triangle
    # (3, 6, 9) onto Table 1's printed landing (6, 9, 11): a COC step (see docs/policy-search.md).
    pol = load_policy("table1-co")
    rep = replay(pol)
    shape = relax(pol.robot, pol.d, pol.start_positions).positions[0]
    inside = gcom_margin(shape, pol.base, pol.axis)  # plain geometry, not tenslab's heuristic
    assert inside > 0  # it does not tip from its printed base
    assert rep.value == pytest.approx(inside, abs=1e-9)
    assert labels(pol, rep.landing.polygons) == [[0, 8, 9]]
    landing = predict_landing(pol.robot, shape, [pol.robot.node(v, "fig5") for v in (6, 5, 3)])
    assert labels(pol, landing.polygons) == [[3, 5, 6], [3, 6, 9], [6, 9, 11]]
    assert landing.step_name(pol.robot) == "COC"


def test_neutral_rests_on_its_base():
    pol = load_policy("neutral-six-rod")
    landing = predict_landing(pol.robot, pol.start_positions, pol.robot.polygons["closed_triangle"][0])
    assert len(landing.polygons) == 1 and landing.at_rest and landing.margins[0] > 0.1
