"""The robot models against the paper's derived topologies (tests/data/topology-*.json)."""

import json
import textwrap

import numpy as np
import pytest
from conftest import TEST_DATA

from tenslab.robots import RobotFileError, load_robot, load_robot_file


def topology(name):
    return json.loads((TEST_DATA / f"topology-{name}.json").read_text())


def labelled(robot, pairs):
    return {frozenset(robot.label(n) for n in p) for p in pairs}


def test_six_rod_matches_topology(six):
    t = topology("six-rod")
    assert labelled(six, six.rods) == {frozenset(r) for r in t["rods"]}
    assert labelled(six, six.edges) == {frozenset(c) for c in t["cables"]}
    assert six.edge_names() == [f"{a}-{b}" for a, b in t["cables"]]  # Table 2 order
    assert labelled(six, six.polygons["closed_triangle"]) == {frozenset(p) for p in t["closed_triangles"]}
    assert labelled(six, six.polygons["open_triangle"]) == {frozenset(p) for p in t["open_triangles"]}
    for fig5, fig8c in t["fig5_to_fig8c"].items():
        assert six.label(six.node(int(fig5), "fig5")) == fig8c


def test_six_rod_open_triangles_miss_one_edge_between_parallel_rods(six):
    t = topology("six-rod")
    missing = {frozenset(m) for m in t["missing_edges"]}
    cables = labelled(six, six.edges)
    for tri in six.polygons["open_triangle"]:
        sides = {frozenset((six.label(a), six.label(b))) for a, b in [(tri[0], tri[1]), (tri[1], tri[2]), (tri[0], tri[2])]}
        assert len(sides & cables) == 2 and len(sides & missing) == 1


def test_twelve_rod_matches_topology(twelve):
    t = topology("twelve-rod")
    assert labelled(twelve, twelve.rods) == {frozenset(r) for r in t["rods"]}
    assert twelve.edge_names() == [f"{a}-{b}" for a, b in t["cables"]]
    for kind, key in [("perpendicular_rectangle", "perpendicular_rectangles"),
                      ("diagonal_rectangle", "diagonal_rectangles"), ("triangle", "triangles")]:
        assert [tuple(twelve.label(n) for n in p) for p in twelve.polygons[kind]] == [tuple(p) for p in t["polygons"][key]]
    assert {twelve.label(i): twelve.label(int(m)) for i, m in enumerate(twelve.mirror)} == \
        {int(k): v for k, v in t["mirror_map"].items()}
    mirror = twelve.mirror_edges()
    for (a, b) in t["mirror_pairs_table4"]:
        e = twelve.parse_edge(f"{a[0]}-{a[1]}")
        assert twelve.edge_name(int(mirror[e])) == f"{b[0]}-{b[1]}"
    for name in ("regular", "neutral_12cm", "initial"):
        coords = t["geometries"][{"regular": "regular_rhombicuboctahedron", "initial": "initial_pq"}.get(name, name)]["coordinates"]
        np.testing.assert_allclose(twelve.geometries[name], np.array(coords)[:, 1:], atol=1e-6)


@pytest.mark.parametrize("name", ["six-rod", "twelve-rod"])
def test_every_node_has_four_cables_and_one_rod(name):
    robot = load_robot(name)
    assert np.all(np.bincount(robot.edges.ravel()) == 4)
    assert sorted(robot.rods.ravel()) == list(range(robot.n_nodes))


def test_six_rod_mirror_is_a_reflection_of_the_initial_geometry(six):
    x = six.initial_positions
    np.testing.assert_allclose(x[six.mirror], x * [-1, 1, 1], atol=1e-12)


def test_spring_model_per_edge_kind(six, twelve):
    assert six.edge_kind == "linear-actuator" and six.springs_per_edge == 2
    np.testing.assert_allclose(six.k_eff, 1193.0 / 2)  # two cords in series
    np.testing.assert_allclose(six.rest_lengths(six.d_neutral), 0.30 + 2 * 0.038)
    assert twelve.edge_kind == "spool" and twelve.springs_per_edge == 1
    np.testing.assert_allclose(twelve.k_eff, 770.6)


GOOD = textwrap.dedent("""
    [robot]
    name = "tiny"
    edge_kind = "spool"
    total_mass_kg = 1.0
    rod_length_m = 1.0
    [spring]
    k_N_per_m = 100.0
    l0_m = 0.01
    [actuation]
    min_m = 0.1
    max_m = 0.5
    neutral_m = 0.3
    [topology]
    rods = [[1, 2], [3, 4]]
    edges = [[1, 3], [2, 4], [1, 4], [2, 3]]
    [polygons]
    face = [[1, 3, 2]]
    [geometries.initial]
    nodes = [[1, 0, 0, 0], [2, 1, 0, 0], [3, 0, 1, 0], [4, 1, 1, 0]]
""")


def write(tmp_path, text):
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def test_a_lab_can_define_its_own_robot(tmp_path):
    robot = load_robot_file(write(tmp_path, GOOD))
    assert robot.n_nodes == 4 and robot.n_edges == 4 and robot.edge_name(2) == "1-4"


@pytest.mark.parametrize("old, new, message", [
    ("rods = [[1, 2], [3, 4]]", "rods = [[1, 2], [2, 4]]", "topology.rods[1]': node 2 is already on another rod"),
    ("edges = [[1, 3], [2, 4], [1, 4], [2, 3]]", "edges = [[1, 3], [2, 4], [1, 9], [2, 3]]", "topology.edges[2]': node 9 is not a node"),
    ("edges = [[1, 3], [2, 4], [1, 4], [2, 3]]", "edges = [[1, 3], [3, 1]]", "topology.edges[1]': duplicates topology.edges[0]"),
    ("edges = [[1, 3], [2, 4], [1, 4], [2, 3]]", "edges = [[1, 2]]", "joins the two ends of a rod"),
    ("min_m = 0.1", "min_m = 0.6", "key 'actuation': min_m (0.6) must be below max_m (0.5)"),
    ("neutral_m = 0.3", "neutral_m = 0.05", "actuation.neutral_m': 0.05 is outside"),
    ("k_N_per_m = 100.0", "k_N_per_m = -1.0", "spring.k_N_per_m': -1.0 is outside the physical range 1 .. 1e+06 N/m"),
    ("k_N_per_m = 100.0", "k_N_per_m = 1e300", "spring.k_N_per_m': 1e+300 is outside the physical range 1 .. 1e+06 N/m"),
    ("k_N_per_m = 100.0", "k_N_per_m = 100.0\nk_N_per_mm = 1.0",
     "key 'spring.k_N_per_mm': unknown key (allowed: k_N_per_m, l0_m)"),
    ("[polygons]", "[polygon]\nface = [[1, 3, 2]]\n[polygons]", "key 'polygon': unknown key (allowed: robot, spring,"),
    ("[geometries.initial]", "[geometries.initial]\nnode = []", "key 'geometries.initial.node': unknown key (allowed: nodes)"),
    ("edge_kind = \"spool\"", "edge_kind = \"piston\"", "robot.edge_kind': 'piston' is not one of"),
    ("rod_length_m = 1.0", "rod_length_m = 2.0", "rod 1-2 is 1.0000 m long"),
    ("[[1, 0, 0, 0], [2, 1, 0, 0],", "[[1, 0, 0, 0],", "no position for node 2"),
    ("total_mass_kg = 1.0\n", "", "robot.total_mass_kg': missing"),
    ("[polygons]", "[polygons\n", "not valid TOML"),
    ("total_mass_kg = 1.0\n", "total_mass_kg = 1.0\nrod_mass_kg = 0.4\n", "0.4 kg x 2 rods = 0.8 kg disagrees"),
    ("total_mass_kg = 1.0\n", "total_mass_kg = 1.0\nrod_radius_m = 0\n",
     "robot.rod_radius_m': 0.0 is outside the physical range 0.0001 .. 0.5 m"),
])
def test_bad_robot_files_name_file_and_key(tmp_path, old, new, message):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(RobotFileError) as info:
        load_robot_file(path)
    assert str(path) in str(info.value) and message in str(info.value)


def test_rod_mass_and_radius_default_to_the_documented_values(tmp_path, six, twelve):
    own = load_robot_file(write(tmp_path, GOOD))
    assert own.rod_mass == 0.5 and own.rod_radius == 0.01  # total / rods; tenslab's default radius
    by_rod = load_robot_file(write(tmp_path, GOOD.replace("total_mass_kg = 1.0", "rod_mass_kg = 0.3")))
    assert by_rod.total_mass == pytest.approx(0.6)
    assert six.rod_mass * 6 == pytest.approx(2.7) and twelve.rod_mass * 12 == pytest.approx(1.8)  # PAPER.md


def test_unknown_robot_and_missing_file(tmp_path):
    with pytest.raises(RobotFileError, match="unknown robot 'nine-rod'"):
        load_robot("nine-rod")
    with pytest.raises(RobotFileError, match="no such robot file"):
        load_robot(tmp_path / "absent.toml")


def test_edges_by_name_and_numbering(six):
    assert six.parse_edge("1-5") == six.parse_edge("5-1") == 0
    assert six.edge_name(six.parse_edge("0-9", "fig5")) == "1-11"
    with pytest.raises(ValueError, match="'1-3' .* is not a cable"):
        six.parse_edge("1-3")
    with pytest.raises(ValueError, match="no node 13"):
        six.parse_edge("1-13")
    with pytest.raises(ValueError, match="unknown numbering 'fig9'"):
        six.parse_edge("1-5", "fig9")
