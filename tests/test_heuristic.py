"""The heuristic against an independent reference and against the neutral shapes' geometry."""

import numpy as np
import pytest

from tenslab.errors import TenslabError
from tenslab.policies.heuristic import axis_frames, candidates, evaluate
from tenslab.relax import relax


def reference_triangle_distances(x, cand):
    """Plain numpy, triangles only: normal from two sides, plane through the first axis node,
    inside = the third vertex's side."""
    com = x.mean(axis=1)
    out = np.empty((len(x), len(cand.axes)))
    for m in range(len(cand.axes)):
        poly = cand.polygons[cand.poly_of[m]]
        a_i, b_i = cand.axes[m]
        third = [v for v in poly if v not in (a_i, b_i)][0]
        a, b, t = x[:, a_i], x[:, b_i], x[:, third]
        n = np.cross(b - a, t - a)
        n /= np.linalg.norm(n, axis=1)[:, None]
        g = com - np.sum((com - a) * n, axis=1)[:, None] * n
        u = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
        w = np.cross(n, u)
        w *= np.sign(np.sum((t - a) * w, axis=1))[:, None]
        out[:, m] = np.sum((g - a) * w, axis=1)
    return out


def test_kernel_matches_independent_reference(six):
    d = np.random.default_rng(3).uniform(0.2, 0.3, (64, six.n_edges))
    batch = relax(six, d)
    for step in ("CO", "OC", "OO"):
        cand = candidates(six, step)
        _, inward = axis_frames(batch.positions, cand)
        np.testing.assert_allclose(inward, reference_triangle_distances(batch.positions, cand), atol=1e-12)


def test_neutral_six_rod_closed_triangle_is_its_inradius(six):
    # The neutral has the centre on every closed triangle's 3-fold axis: the GCoM is the
    # triangle's centroid, and its distance to each side the inradius edge / (2 sqrt 3).
    h = evaluate(six.initial_positions[None], candidates(six, "CO"))
    edge = np.linalg.norm(np.diff(six.initial_positions[six.edges[0]], axis=0))
    assert h.value[0] == pytest.approx(edge / (2 * np.sqrt(3)), abs=1e-9)
    assert h.gcom[0, 0] == pytest.approx(0.0, abs=1e-9)  # the GCoM is opposite the axis midpoint


def test_neutral_twelve_rod_perpendicular_rectangle_is_half_its_side(twelve):
    x = twelve.geometries["neutral_12cm"]
    h = evaluate(x[None], candidates(twelve, "PD"))
    assert h.value[0] == pytest.approx(0.180851 / 2, abs=2e-6)  # face edge of topology-twelve-rod.json


def test_sign_and_frame_on_a_hand_made_shape():
    # A triangle on z = 0 with axis 0-1 along the x axis (inside: y > 0), and three nodes
    # high above: the GCoM is the mean of all six nodes' (x, y).
    from tenslab.policies.heuristic import Candidates
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    cand = Candidates(np.array([[0, 1, 2]]), np.array([0]), np.array([[0, 1]]))
    for above_y, expected_y in ((-0.6, (1 - 1.8) / 6), (0.6, (1 + 1.8) / 6)):
        x = np.vstack([tri, [[0.9, above_y, 1.0]] * 3])[None]
        along, inward = axis_frames(x, cand)
        assert inward[0, 0] == pytest.approx(expected_y)  # negative: beyond the axis
        assert along[0, 0] == pytest.approx((1 + 2.7) / 6 - 0.5)  # from the axis midpoint x = 0.5


def test_non_converged_scores_infinity(six):
    batch = relax(six, np.random.default_rng(0).uniform(0.2, 0.3, (2, six.n_edges)), max_iter=3)
    h = evaluate(batch.positions, candidates(six, "CO"), batch.converged)
    assert not batch.converged.any() and np.isinf(h.value).all()


def test_candidates_of_each_mode(six, twelve):
    assert len(candidates(six, "CO").axes) == 8 * 3  # every side of a closed triangle leads to an open one
    assert len(candidates(six, "OC").axes) == 12 * 2  # not the missing edge: that is an OO step
    assert len(candidates(six, "OO").axes) == 12
    assert len(candidates(twelve, "PD").axes) == 6 * 4
    assert len(candidates(twelve, "DP").axes) == 12 * 2
    base = [six.node(v, "fig5") for v in (0, 8, 9)]
    assert len(candidates(six, "CO", base).axes) == 3
    fixed = candidates(six, "CO", base, [six.node(v, "fig5") for v in (9, 8)])
    assert [fixed.axis(0)] == [(six.node(9, "fig5"), six.node(8, "fig5"))]


@pytest.mark.parametrize("step, base, axis, message", [
    ("XY", None, None, "unknown step type"),
    ("CO", (8, 9, 11), None, "is an open_triangle"),
    ("CO", (0, 8, 11), None, "not an outer polygon"),
    ("OC", (8, 9, 11), (8, 11), "leads to an open_triangle"),
    ("CO", (0, 8, 9), (0, 3), "not a side"),
])
def test_candidates_reject_bad_input(six, step, base, axis, message):
    nodes = lambda t: None if t is None else [six.node(v, "fig5") for v in t]  # noqa: E731
    with pytest.raises(TenslabError, match=message):
        candidates(six, step, nodes(base), nodes(axis), numbering="fig5")
