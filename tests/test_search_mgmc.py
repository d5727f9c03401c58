"""MGMC: reproducible from its seed, keeps the best, beats greedy with the paper's settings."""

import csv

import numpy as np
import pytest

from tenslab.policies import load_policy
from tenslab.policies.greedy import greedy
from tenslab.policies.mgmc import STAT_COLUMNS, mgmc, plot_stats, write_stats_csv
from tenslab.policies.replay import replay


def small(robot, step, seed=1, **kw):
    return mgmc(robot, step, generations=4, samples=40, delta=0.01, seed=seed, **kw)


def test_reproducible_from_the_seed(six):
    a, b, c = small(six, "CO", 7), small(six, "CO", 7), small(six, "CO", 8)
    np.testing.assert_array_equal(a.policy.d, b.policy.d)
    np.testing.assert_array_equal(a.stats["mean_m"], b.stats["mean_m"])
    assert not np.array_equal(a.policy.d, c.policy.d)


def test_best_is_kept_and_statistics_are_consistent(six):
    result = small(six, "CO")
    s = result.stats
    assert np.all(np.diff(s["best_so_far_m"]) <= 0)
    assert np.all(s["best_so_far_m"] <= s["min_m"] + 1e-15)
    assert np.all(s["min_m"] <= s["mean_m"]) and np.all(s["std_m"] >= 0)
    # the policy is replayed from the start geometry, the search warm-started: the same
    # equilibrium within the solver's 1e-6 N tolerance (~1e-9 m)
    assert result.value == pytest.approx(s["best_so_far_m"][-1], abs=1e-7)
    assert result.evaluations == 4 * 40
    d = result.policy.d
    assert np.all((d >= six.d_min - 1e-15) & (d <= six.d_max + 1e-15))


def test_later_generations_stay_within_delta_of_the_best(six):
    # with delta 1 mm, the final best is within 1 mm per generation of the first one's
    result = mgmc(six, "CO", generations=3, samples=30, delta=0.001, seed=2)
    first = mgmc(six, "CO", generations=1, samples=30, delta=0.001, seed=2)
    assert np.abs(result.policy.d - first.policy.d).max() <= 2 * 0.001 + 1e-12


def test_twelve_rod_policies_are_mirror_pairs(twelve):
    result = small(twelve, "PD")
    mirror = twelve.mirror_edges()
    np.testing.assert_array_equal(result.policy.d, result.policy.d[mirror])
    self_mirror = mirror == np.arange(twelve.n_edges)
    assert np.all(result.policy.d[self_mirror] == twelve.d_neutral[self_mirror])
    assert result.policy.style == "mirror_pairs_m"


def test_paper_settings_six_rod_co_beat_greedy(six):
    result = mgmc(six, "CO", generations=30, samples=500, delta=0.01, seed=1)
    greedy_value = greedy(six, "CO").value
    assert result.evaluations == 15_000 and result.non_converged == 0
    assert result.value < greedy_value < 0
    # also below the paper's own Table 2 policy (its MGMC answer), scored in this model
    assert result.value < replay(load_policy("table2-mgmc-co")).value
    assert replay(result.policy).problems() == []  # converges, tips, lands where its file says


@pytest.mark.parametrize("step, base, axis", [("PD", (2, 4, 6, 8), (2, 8)), ("DP", (2, 8, 21, 23), (2, 8))])
def test_paper_settings_twelve_rod_beat_greedy(twelve, step, base, axis):
    idx = lambda t: [twelve.node(v) for v in t]  # noqa: E731
    result = mgmc(twelve, step, generations=25, samples=100, delta=0.01, seed=1)
    greedy_value = greedy(twelve, step, base=idx(base), axis=idx(axis)).value
    assert result.value < greedy_value < 0


def test_csv_and_plot(six, tmp_path):
    result = small(six, "CO")
    write_stats_csv(result, tmp_path / "s.csv")
    rows = list(csv.DictReader(open(tmp_path / "s.csv")))
    assert tuple(rows[0]) == STAT_COLUMNS and len(rows) == 4
    assert float(rows[-1]["best_so_far_m"]) == pytest.approx(result.value, abs=1e-7)
    plot_stats(result, tmp_path / "s.png")
    assert (tmp_path / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rod_contact_scores_shapes_whose_rods_do_not_pass_through_each_other(twelve):
    """--rod-contact: the twelve-rod's Table 4 DP shape has its rods crossing in the paper's model
    (mirror half, no contact); with rod contact the full model keeps them apart, and the
    heuristic changes with the shape."""
    from tenslab.policies.space import search_space
    from tenslab.relax.scene import rod_gaps

    pol = load_policy("table4-mgmc-dp", twelve)
    paper = search_space(twelve, "DP", base=pol.base, axis=pol.axis, neutral=pol.neutral_d)
    touching = search_space(twelve, "DP", base=pol.base, axis=pol.axis, neutral=pol.neutral_d, rod_contact=True)
    assert not paper.rod_contact and paper.scene.mirror_half and not paper.scene.rod_contact
    assert touching.scene.rod_contact and not touching.scene.mirror_half
    a, b = paper.score(pol.d[None]), touching.score(pol.d[None])
    assert a.batch.converged.all() and b.batch.converged.all()
    assert rod_gaps(twelve, a.batch.positions[0]).min() < -0.01  # rods 1 cm or more into each other
    assert rod_gaps(twelve, b.batch.positions[0]).min() > -0.001  # the contact's penalty: under 1 mm
    assert abs(float(a.value[0]) - float(b.value[0])) > 0.005


def test_mgmc_with_rod_contact_keeps_its_rods_apart(twelve):
    pol = load_policy("table4-mgmc-dp", twelve)
    result = mgmc(twelve, "DP", generations=1, samples=4, delta=0.01, seed=1, base=pol.base, axis=pol.axis,
                  neutral=pol.neutral_d, start=pol.d, rod_contact=True)
    from tenslab.relax.scene import rod_gaps
    assert result.space.rod_contact
    assert rod_gaps(twelve, result.scored.batch.positions[0]).min() > -0.001


def test_cli_rod_contact_is_opt_in_and_said(tmp_path):
    import json

    from click.testing import CliRunner

    from tenslab.cli import main
    args = ["search", "mgmc", "--robot", "twelve-rod", "--step", "DP", "--base", "2 8 21 23", "--axis", "2 8",
            "--generations", "1", "--samples", "3", "--json"]
    runs = {}
    for flag in ([], ["--rod-contact"]):
        out = tmp_path / ("on" if flag else "off")
        r = CliRunner().invoke(main, args + flag + ["--out", str(out)])
        assert r.exit_code == 0, r.output
        runs[bool(flag)] = json.loads(r.output)["search"]["rod_contact"], (out.with_suffix(".toml")).read_text()
    assert runs[False][0] is False and runs[True][0] is True
    assert "--rod-contact" in runs[True][1].splitlines()[0] and "--rod-contact" not in runs[False][1]
