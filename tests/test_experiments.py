"""Experiment files: the shipped ones, the schema and its documentation, bad files, measurement files."""

import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from runner_helpers import experiment_text, sim_url, write_experiment

from tenslab.cli import main
from tenslab.experiments.loader import load_experiment, shipped_experiments
from tenslab.experiments.schema import SECTIONS, STEP_KEYS, ExperimentFileError

DOC = Path(__file__).resolve().parents[1] / "docs" / "experiment-format.md"


def test_shipped_experiments_load_and_plan_what_their_comments_say():
    assert {"table3", "table3-manual", "forward-roll"} <= set(shipped_experiments())
    table3 = load_experiment("table3")
    assert table3.port.startswith("sim://six-rod") and table3.measure_source == "firmware"
    assert [u.key for u in table3.units] == ["1.1.1"]
    assert [p.name for p in table3.units[0].parts] == ["table2-mgmc-co"]
    manual = load_experiment("table3-manual")
    assert manual.port is None and manual.measure_source == "manual"
    roll = load_experiment("forward-roll")
    assert roll.scene == "ground" and len(roll.units) == 3
    assert all(len(u.parts) == 2 for u in roll.units)  # each a COC step: CO then OC, mapped by symmetry
    assert [roll.robot.polygon_type(p.base) for p in roll.units[0].parts] == ["closed_triangle", "open_triangle"]


def test_port_defaults_to_the_simulated_robot(tmp_path):
    text = experiment_text("x").replace('port = "x"\n', "")
    exp = load_experiment(write_experiment(tmp_path, text))
    assert exp.port == "sim://six-rod"
    assert load_experiment(write_experiment(tmp_path, text), port="socket://127.0.0.1:9").port == "socket://127.0.0.1:9"


def test_every_key_of_the_schema_is_documented():
    doc = DOC.read_text()
    for section, keys in SECTIONS.items():
        assert f"[{section}]" in doc
        for key in keys:
            assert f"`{section}.{key.name}`" in doc, f"{section}.{key.name} is not in {DOC.name}"
    for key in STEP_KEYS:
        assert f"`steps.{key.name}`" in doc, f"steps.{key.name} is not in {DOC.name}"


BAD = [
    # (change to a good file, key the message must name)
    (("[settle]\n", "[settle]\ntolerance = 1\n"), "settle.tolerance"),
    (("ramp_speed_m_per_s = 0.2", 'ramp_speed_m_per_s = "fast"'), "motion.ramp_speed_m_per_s"),
    (("hold_s = 0.1", "hold_s = -1"), "settle.hold_s"),
    (("timeout_s = 5.0", "timeout_s = 0"), "settle.timeout_s"),
    (('source = "firmware"', 'source = "laser"'), "measure.source"),
    (('source = "firmware"', 'source = "manual"'), "measure.file"),
    (('robot = "six-rod"', 'robot = "eight-rod"'), "experiment.robot"),
    (('robot = "six-rod"\n', ""), "experiment.robot"),
    (('robot = "six-rod"', 'robot = "six-rod"\nnumbering = "fig9"'), "experiment.numbering"),
    (('policy = "table2-mgmc-co"', 'policy = "no-such-policy"'), "steps[0].policy"),
    (('policy = "table2-mgmc-co"', 'policy = "table1-pd"'), "steps[0].policy"),  # a twelve-rod policy
    (('policy = "table2-mgmc-co"', 'policy = "table2-mgmc-co"\nchain = ["table1-oc"]'), "steps[0]"),
    (('policy = "table2-mgmc-co"', 'policy = "table2-mgmc-co"\ncount = 2'), "steps[0].count"),
    (('policy = "table2-mgmc-co"', 'primitive = "forward"'), "steps[0].policies"),
    (('policy = "table2-mgmc-co"', 'primitive = "backward"\npolicies = ["table2-mgmc-co"]'), "steps[0].primitive"),
    (('policy = "table2-mgmc-co"', 'chain = ["table2-mgmc-co", 3]'), "steps[0].chain"),
    (('policy = "table2-mgmc-co"', 'policy = "table2-mgmc-co"\nrepeat = 0'), "steps[0].repeat"),
    (('policy = "table2-mgmc-co"', 'policy = "table2-mgmc-co"\nrecover = "yes"'), "steps[0].recover"),
    (("[faults]", "[fault]"), "fault"),
    (("retries = 3", "retries = 1.5"), "faults.retries"),
]


@pytest.mark.parametrize("change, key", BAD, ids=[key for _, key in BAD])
def test_a_bad_file_names_the_key(tmp_path, change, key):
    good = experiment_text("sim://six-rod")
    assert change[0] in good
    path = write_experiment(tmp_path, good.replace(change[0], change[1], 1))
    with pytest.raises(ExperimentFileError) as err:
        load_experiment(path)
    assert f"'{key}'" in str(err.value)
    assert str(path) in str(err.value)


def test_no_steps_and_no_robot_for_a_firmware_source_are_refused(tmp_path):
    good = experiment_text("sim://six-rod")
    with pytest.raises(ExperimentFileError, match="'steps'"):
        load_experiment(write_experiment(tmp_path, good.split("[[steps]]")[0]))
    with pytest.raises(ExperimentFileError, match="'experiment.port'"):
        load_experiment(write_experiment(tmp_path, experiment_text("none")))
    with pytest.raises(ExperimentFileError, match="not valid TOML"):
        load_experiment(write_experiment(tmp_path, good + "\n[[steps\n"))


def test_a_bad_file_on_the_command_line_sends_nothing_to_the_robot(tmp_path):
    import tenslab.sim
    url = sim_url()
    text = experiment_text(url).replace("hold_s = 0.1", "hold_s = -1")
    result = CliRunner().invoke(main, ["run", str(write_experiment(tmp_path, text)), "--runs-dir", str(tmp_path / "runs")])
    assert result.exit_code != 0
    assert "settle.hold_s" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "runs").exists()  # no run folder either
    sim = tenslab.sim.attach(url)  # a robot nobody ever opened: no connection, no frame received
    assert sim.stats.connections == 0 and sim.firmware.stats.frames == 0
    tenslab.sim.discard(url)


def test_manual_measurements_by_step_and_stage(tmp_path):
    csv = "step,stage,edge,measured_cm\n1,deformation,1-5,43.2\n1,deformation,2-7,33.5\n1,recovery,1-5,40.0\n"
    exp = load_experiment(_manual(tmp_path, csv))
    robot = exp.robot
    lengths, positions = exp.measurements.lookup(1, 1, "deformation")
    assert positions is None
    assert lengths[robot.parse_edge("1-5")] == pytest.approx(0.432)
    assert lengths[robot.parse_edge("2-7")] == pytest.approx(0.335)
    assert np.isnan(lengths[robot.parse_edge("1-6")])  # not typed in: not measured
    assert exp.measurements.lookup(1, 0, "recovery")[0][robot.parse_edge("1-5")] == pytest.approx(0.40)
    assert exp.measurements.lookup(2, 1, "deformation") is None
    assert exp.measurements.lookup(1, 0, "rest") is None


def _manual(tmp_path, csv, kind="manual"):
    (tmp_path / "m.csv").write_text(csv)
    text = experiment_text("none", source=kind).replace(f'source = "{kind}"', f'source = "{kind}"\nfile = "m.csv"')
    return write_experiment(tmp_path, text)


@pytest.mark.parametrize("csv, where", [
    ("edge,measured_cm\n1-5,43.2\n1-2,40\n", "line 3"),  # 1-2 is a rod, not a cable
    ("edge,measured_cm\n1-5,abc\n", "measured_cm"),
    ("edge,measured_cm\n1-5,-3\n", "measured_cm"),
    ("edge,cm\n1-5,43\n", "measured_cm"),
    ("step,edge,measured_cm\n0,1-5,43\n", "column 'step'"),
    ("stage,edge,measured_cm\nrolling,1-5,43\n", "column 'stage'"),
    ("edge,measured_cm\n1-5,43\n1-5,44\n", "twice"),
])
def test_bad_manual_files_name_line_and_column(tmp_path, csv, where):
    with pytest.raises(ExperimentFileError) as err:
        load_experiment(_manual(tmp_path, csv))
    assert "'measure.file'" in str(err.value) and where in str(err.value)


def test_mocap_positions_give_the_lengths_between_their_nodes(six, tmp_path):
    x = six.initial_positions * 1.01 + np.array([1.0, 2.0, 0.5])  # any frame of the capture
    rows = "".join(f"{six.label(n)},{x[n, 0]:.17g},{x[n, 1]:.17g},{x[n, 2]:.17g}\n" for n in range(six.n_nodes))
    exp = load_experiment(_manual(tmp_path, "node,x_m,y_m,z_m\n" + rows, kind="mocap"))
    lengths, positions = exp.measurements.lookup(1, 1, "deformation")
    np.testing.assert_allclose(positions, x)
    expected = np.linalg.norm(x[six.edges[:, 1]] - x[six.edges[:, 0]], axis=1)
    np.testing.assert_allclose(lengths, expected, rtol=1e-12)
    with pytest.raises(ExperimentFileError, match=re.escape("lack node(s) 12")):
        load_experiment(_manual(tmp_path, "node,x_m,y_m,z_m\n" + rows.rsplit("\n", 2)[0] + "\n", kind="mocap"))
