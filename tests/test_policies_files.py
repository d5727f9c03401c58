"""Shipped policies: they load, replay, report heuristic, energies and landing; writing and reading back."""

import tomllib

import numpy as np
import pytest

from tenslab.errors import TenslabError
from tenslab.policies import load_policy, shipped_policies
from tenslab.policies.files import policy_from_dict, policy_to_toml, write_policy
from tenslab.policies.replay import replay

NAMED = ["table1-co", "table1-oc", "table1-oo", "table1-pd", "table1-dp",
         "table2-mgmc-co", "table4-mgmc-pd", "table4-mgmc-dp"]
# tests/test_search_verify.py rolls them
PLANT_VERIFIED = ["table2-mgmc-co-plant", "table4-mgmc-pd-plant", "table4-mgmc-dp-plant"]


def test_every_named_policy_is_shipped():
    assert set(NAMED) | set(PLANT_VERIFIED) | {"neutral-six-rod", "neutral-twelve-rod-16cm", "neutral-twelve-rod-12cm"} \
        == set(shipped_policies())


@pytest.mark.parametrize("name", shipped_policies())
def test_shipped_policy_replays_and_reports(name):
    rep = replay(load_policy(name))
    assert rep.result.converged, rep.result.message
    assert np.isfinite(rep.value)
    assert rep.landing.polygons[0] == rep.heuristic.base(0) or rep.policy.base is not None
    assert len(rep.landing.polygons) >= 1 and rep.landing.at_rest
    energies = rep.energies()
    assert set(energies["energy_J"]) == {"springs", "paper_edge"} == set(energies["actuation_energy_J"])


@pytest.mark.parametrize("name", ["table2-mgmc-co", "table4-mgmc-pd", "table4-mgmc-dp"])
def test_mgmc_policies_of_the_paper_tip(name):
    rep = replay(load_policy(name))
    assert rep.value < 0
    assert rep.problems() == []
    # the base and axis written into the file are where the heuristic is lowest
    assert frozenset(rep.heuristic_min.base(0)) == frozenset(rep.policy.base)
    assert frozenset(rep.heuristic_min.axis(0)) == frozenset(rep.policy.axis)


def test_twelve_rod_mgmc_steps_are_those_of_the_topology():
    # tests/data/topology-twelve-rod.json "steps": PD (2,4,6,8) -> (2,8,21,23) and back, axis (2,8)
    for name, start, land in (("table4-mgmc-pd", {2, 4, 6, 8}, {2, 8, 21, 23}),
                              ("table4-mgmc-dp", {2, 8, 21, 23}, {2, 4, 6, 8})):
        pol = load_policy(name)
        labels = lambda t: {pol.robot.label(v) for v in t}  # noqa: E731
        assert labels(pol.base) == start and labels(pol.landing) == land and labels(pol.axis) == {2, 8}
        assert labels(replay(pol).landing.rest) == land


@pytest.mark.parametrize("name", shipped_policies())
def test_write_and_read_back_is_the_same_policy(name, tmp_path):
    pol = load_policy(name)
    path = write_policy(pol, tmp_path / "p.toml", comments=("a test",))
    back = load_policy(str(path))
    np.testing.assert_array_equal(back.d, pol.d)
    np.testing.assert_array_equal(back.neutral_d, pol.neutral_d)
    assert (back.step, back.base, back.axis, back.landing, back.start_geometry, back.style) == \
           (pol.step, pol.base, pol.axis, pol.landing, pol.start_geometry, pol.style)
    assert path.read_text().startswith("# a test\n")


def test_write_in_another_numbering():
    pol = load_policy("table1-co")  # fig5 file
    text = policy_to_toml(pol, numbering="fig8c")
    back = policy_from_dict(tomllib.loads(text), "x")
    assert back.numbering == "fig8c" and back.base == pol.base
    np.testing.assert_array_equal(back.d, pol.d)


def bad(text):
    return lambda: policy_from_dict(tomllib.loads(text), "bad.toml")


@pytest.mark.parametrize("text, message", [
    ('[policy]\nrobot = "six-rod"\nstep = "XY"\n[actuation]\nactuated = []', "not a step type"),
    ('[policy]\nrobot = "six-rod"\nstep = "CO"\nbase = [1, 3, 5]\n[actuation]\nactuated = []', "is a open_triangle"),
    ('[policy]\nrobot = "six-rod"\nbase = [1, 2, 3]\n[actuation]\nactuated = []', "not an outer polygon"),
    ('[policy]\nrobot = "six-rod"\n[actuation]\nactuated = ["1-2"]', "not a cable"),
    ('[policy]\nrobot = "six-rod"\n[actuation]\nlengths_m = {"1-5" = 0.35}', "outside the robot's range"),
    ('[policy]\nrobot = "six-rod"\n[actuation]\nlengths_m = {"1-5" = "long"}', "expected a length"),
    ('[policy]\nrobot = "six-rod"\n[actuation]', "give exactly one of"),
    ('[policy]\n[actuation]\nactuated = []', "policy.robot"),
])
def test_bad_files_say_what_is_wrong(text, message):
    with pytest.raises(TenslabError, match=message):
        bad(text)()


def test_malformed_toml_and_unknown_name(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[policy\n")
    with pytest.raises(TenslabError, match="not valid TOML"):
        load_policy(str(path))
    with pytest.raises(TenslabError, match="unknown policy"):
        load_policy("table9-xx")
