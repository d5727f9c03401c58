"""Averaged measurement (issue 21 item 5): `measure.readings = N` measures every stage as the mean
of N readings, with their spread in the journal and report.md; on the simulated robot (1 mm rms
sensor noise) the scatter of the means shrinks as 1/sqrt(N)."""

import numpy as np
import pytest
from runner_helpers import experiment_text, sim_url, write_experiment

from tenslab.experiments.loader import load_experiment
from tenslab.experiments.schema import ExperimentFileError
from tenslab.runner import session


def _text(n, source="firmware", port=None, repeat=3):
    text = experiment_text(port or sim_url(), f'policy = "table2-mgmc-co"\nrepeat = {repeat}', source=source)
    return text.replace(f'[measure]\nsource = "{source}"', f'[measure]\nsource = "{source}"\nreadings = {n}')


def _scatter(records) -> float:
    """rms difference between repeats of the same stage's measured lengths, / sqrt(2): the
    scatter of one measurement (the simulated robot's true shape is the same at every repeat)."""
    by_stage: dict = {}
    for c in (r for r in records if r["kind"] == "comparison"):
        by_stage.setdefault((c["stage"], c["part"]), []).append(np.asarray(c["measured_m"]))
    diffs = np.concatenate([np.diff(np.array(v), axis=0).ravel() for v in by_stage.values()])
    return float(np.sqrt(np.mean(diffs ** 2) / 2))


def test_the_mean_of_n_readings_scatters_one_over_sqrt_n_as_much(tmp_path):
    scatter = {}
    for n in (1, 16):
        exp = load_experiment(write_experiment(tmp_path, _text(n), name=f"n{n}.toml"))
        assert exp.measure_readings == n
        out = session.start(exp, runs_dir=tmp_path / f"runs{n}")
        assert out.status == "completed", out.reason
        records = out.run.records()
        scatter[n] = _scatter(records)
        comparisons = [r for r in records if r["kind"] == "comparison"]
        assert len(comparisons) == 9  # 3 repeats x rest, deformation, recovery
        measured = [r for r in records if r["kind"] == "sample" and r["phase"] == "measure"]
        assert len(measured) == 9 * n  # every reading is in the journal
        if n == 1:
            assert "readings" not in comparisons[0] and "spread mm" not in out.report
            continue
        for c in comparisons:
            assert c["readings"] == n
            spread = np.asarray(c["reading_spread_m"])
            # the readings' own spread is the sensor's 1 mm noise; the mean's error spread / sqrt(N)
            assert 0.6e-3 < c["median_reading_spread_m"] < 1.4e-3
            np.testing.assert_allclose(c["mean_error_m"], spread / 4.0)
        assert "| spread mm (16 readings) |" in out.report
        assert "Measured lengths are the mean of 16 readings per edge" in out.report
    print(f"scatter of a measured length: {scatter[1] * 1000:.3f} mm (1 reading), {scatter[16] * 1000:.3f} mm "
          f"(mean of 16); ratio {scatter[1] / scatter[16]:.2f}, sqrt(16) = 4")
    assert 0.75e-3 < scatter[1] < 1.3e-3  # the simulated sensors' 1 mm
    # stated tolerance: the ratio within 30 % of sqrt(16) = 4 (each scatter is an rms over 144
    # differences: about 7 % statistical error each; measured 4.25 and 2.23 for N = 4)
    assert 4.0 / 1.3 < scatter[1] / scatter[16] < 4.0 * 1.3


@pytest.mark.parametrize("value, words", [
    (0, "key 'measure.readings': 0 is outside the physical range 1 .. 100"),
    (101, "key 'measure.readings': 101 is outside the physical range 1 .. 100"),
    (2.5, "key 'measure.readings': expected an integer, got 2.5"),
])
def test_readings_out_of_range_is_one_line_naming_the_key(tmp_path, value, words):
    with pytest.raises(ExperimentFileError, match=words.replace("(", r"\(").replace(")", r"\)")):
        load_experiment(write_experiment(tmp_path, _text(value)))


def test_readings_average_the_robots_sensors_only(tmp_path):
    text = _text(4, source="manual", port="none").replace('source = "manual"',
                                                          'source = "manual"\nfile = "table3"')
    with pytest.raises(ExperimentFileError, match="measure.readings': 4 readings are averaged from the robot's "
                                                  "sensors only"):
        load_experiment(write_experiment(tmp_path, text))
