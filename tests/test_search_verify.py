"""Searches verified by physics: batched rolls, `search ... --verify plant`, the plant-verified policies."""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner

from tenslab.cli import main
from tenslab.physics.rolling import plant_neutral, roll, roll_batch
from tenslab.policies import load_policy


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def perturbed(pol, n, seed):
    rng = np.random.default_rng(seed)
    r = pol.robot
    return [dataclasses.replace(pol, name=f"c{k}", d=np.clip(pol.d + rng.uniform(-0.01, 0.01, pol.d.shape), r.d_min, r.d_max))
            for k in range(n)]


def test_a_batch_rolls_each_policy_as_a_roll_of_it_alone():
    """MuJoCo's batch steps each simulation from its own full state: the same trajectory, bit for bit,
    as one plant stepping it (frames compared exactly), whatever the other simulations do."""
    pol = load_policy("table2-mgmc-co")
    pols = [pol] + perturbed(pol, 2, seed=3)
    neutral = plant_neutral(pol.robot, pol.neutral_d, pol.start_positions)
    alone = [roll(p, ramp_s=2.0, settle_s=1.5, neutral_positions=neutral) for p in pols]
    together = roll_batch(pols, ramp_s=2.0, settle_s=1.5, neutral_positions=neutral, nthread=2)
    assert len(together) == len(pols)
    for a, b in zip(alone, together):
        assert a.bases == b.bases and a.rest_base == b.rest_base and a.at_rest == b.at_rest
        assert a.tip_s == b.tip_s and a.distance_m == b.distance_m and a.max_tension_N == b.max_tension_N
        assert a.sim_seconds == b.sim_seconds
        np.testing.assert_array_equal(a.frames, b.frames)
    # the candidates differ: a batch that ran one policy for all would not pass the frame check
    assert not np.array_equal(together[0].frames, together[1].frames)


def test_the_screen_stops_a_simulation_once_it_stands_still():
    pol = load_policy("table2-mgmc-co")
    full = roll(pol)
    screen = roll_batch([pol], stop_at_rest=True, nthread=1)[0]
    assert screen.sim_seconds < full.sim_seconds - 1.0  # 1 s after the ramp's end, not 4
    assert screen.bases == full.bases and screen.rest_base == full.rest_base and screen.at_rest
    assert screen.tip_s == full.tip_s


def test_mgmc_verify_plant_writes_a_policy_that_lands_where_its_file_says(tmp_path):
    """A smaller search than the issue's (around Table 2, whose own roll overshoots onto (2,8,11)):
    the policy it writes lands on the plant where the file says, as `policy roll` finds it."""
    prefix = tmp_path / "P"
    result = run("search", "mgmc", "--robot", "six-rod", "--step", "CO", "--base", "2 7 9", "--seed", 1,
                 "--generations", 2, "--samples", 40, "--from", "table2-mgmc-co", "--verify", "plant",
                 "--verify-candidates", 12, "--out", prefix, "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    v = out["verify"]
    assert v["found"] and v["rolled"] >= 1 and v["landed"] >= 1
    chosen = v["candidates"][v["chosen_rank"]]
    assert chosen["lands"] and chosen["plant_rest_base"] is not None
    assert sorted(chosen["plant_rest_base"]) == sorted(chosen["landing"])
    # every candidate ranked better than the chosen one was rolled and missed
    assert all(c["lands"] is False for c in v["candidates"][:v["chosen_rank"]])
    assert v["gives_up_m"] == pytest.approx(v["heuristic_m"] - v["unverified_heuristic_m"])
    assert v["heuristic_m"] <= 0.0
    assert sorted(v["plant"]["rest_base"]) == sorted(chosen["landing"]) and v["plant"]["at_rest"]
    rolled = json.loads(run("policy", "roll", f"{prefix}.toml", "--json").output)
    assert rolled["lands_as_file"] is True and rolled["tip_s"] is not None
    assert sorted(rolled["expected_landing"]) == sorted(chosen["landing"])
    assert rolled["bases"] == v["plant"]["bases"]


def test_greedy_collects_hits_past_its_answer():
    from tenslab.policies.greedy import greedy
    robot = load_policy("table1-co").robot
    base = tuple(robot.node(n, "fig5") for n in (0, 8, 9))
    one = greedy(robot, "CO", base=base)
    many = greedy(robot, "CO", base=base, collect=4)
    assert one.found and many.found
    np.testing.assert_array_equal(one.policy.d, many.policy.d)  # the answer does not change
    assert many.hits is not None and len(many.hits) == 4
    np.testing.assert_array_equal(many.hits[0], one.policy.d)
    assert len({h.tobytes() for h in many.hits}) == 4


@pytest.mark.parametrize("name, paper", [("table2-mgmc-co-plant", "table2-mgmc-co"),
                                         ("table4-mgmc-pd-plant", "table4-mgmc-pd"),
                                         ("table4-mgmc-dp-plant", "table4-mgmc-dp")])
def test_plant_verified_variants_land_where_they_say_at_friction_0_8(name, paper):
    """The paper's policy rolls on past its landing (tests/test_policy_roll.py); its variant stops there."""
    pol, original = load_policy(name), load_policy(paper)
    assert pol.step == original.step and set(pol.base) == set(original.base)
    assert set(pol.landing) == set(original.landing)  # the paper's step, landing as the paper expects
    result = roll(pol, friction=0.8)
    assert result.lands_on(pol.landing), (result.bases, result.rest_base)
    assert [set(b) for b in result.bases] == [set(pol.base), set(pol.landing)]  # no roll past it and back


def test_the_issue_command_writes_a_policy_that_policy_roll_shows_landing_where_it_says(tmp_path):
    """Issue 21's acceptance, as typed (the paper's 30 x 500 by default; about a minute on 2 shared cores)."""
    prefix = tmp_path / "P"
    result = run("search", "mgmc", "--robot", "six-rod", "--step", "CO", "--base", "2 7 9", "--seed", 1,
                 "--verify", "plant", "--out", prefix, "--no-progress")
    assert result.exit_code == 0, result.output
    assert "verified on the plant" in result.output and "chosen: candidate" in result.output
    rolled = run("policy", "roll", f"{prefix}.toml", "--json")
    assert rolled.exit_code == 0, rolled.output
    out = json.loads(rolled.output)
    assert out["lands_as_file"] is True and out["at_rest"]
    assert sorted(out["rest_base"]) == sorted(out["expected_landing"])
    assert out["tip_s"] is not None and 0.0 < out["tip_s"] < 5.0  # it tips during the 5 s ramp


def test_verify_refuses_bad_roll_settings():
    result = run("search", "mgmc", "--robot", "six-rod", "--step", "CO", "--generations", 1, "--samples", 2,
                 "--verify", "plant", "--friction", "-1")
    assert result.exit_code == 1 and result.output.strip() == "Error: --friction -1.0 is outside the physical range 0 .. 10"


def test_greedy_verify_plant_returns_a_hit_that_lands_and_says_what_it_gives_up(tmp_path):
    """Greedy's first answer on (0,8,9) is not the one that stops where it says on the plant."""
    prefix = tmp_path / "G"
    result = run("search", "greedy", "--robot", "six-rod", "--step", "CO", "--base", "0 8 9", "--numbering", "fig5",
                 "--verify", "plant", "--verify-candidates", 4, "--out", prefix, "--json")
    assert result.exit_code == 0, result.output
    v = json.loads(result.output)["verify"]
    assert v["found"] and v["offered"] == 4
    assert v["gives_up_m"] == pytest.approx(v["heuristic_m"] - v["unverified_heuristic_m"])
    rolled = json.loads(run("policy", "roll", f"{prefix}.toml", "--json").output)
    assert rolled["lands_as_file"] is True
    assert sorted(rolled["rest_base"]) == sorted(v["candidates"][v["chosen_rank"]]["landing"])
