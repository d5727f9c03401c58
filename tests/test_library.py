"""The library surface: SolverOptions, Model, the lazy public API, the error hierarchy."""

import subprocess
import sys

import numpy as np
import pytest
from test_calibration_files import fake_fit

import tenslab
from tenslab.calibration.files import in_robot_document, save_calibration
from tenslab.relax import SolverOptions, SolverOptionsError, relax


def test_presets_and_overrides():
    assert SolverOptions.preset("fast") == SolverOptions(1e-3, 20_000, "fast")
    assert SolverOptions.preset("precise").tol == 1e-9 and SolverOptions.preset("precise").max_iter == 100_000
    assert SolverOptions.resolve(None) == SolverOptions()  # balanced, recorded as not named
    assert SolverOptions.resolve("precise", max_iter=5).max_iter == 5
    assert SolverOptions.from_manifest(SolverOptions.preset("fast").manifest()) == SolverOptions.preset("fast")


def test_a_fast_search_is_reported_at_balanced():
    # the one rule `tenslab search` and the sweeps' tasks both follow (SolverOptions.for_report)
    assert SolverOptions.preset("fast").for_report() == SolverOptions(1e-6, 20_000, "balanced")
    assert SolverOptions.resolve("fast", max_iter=7).for_report() == SolverOptions(1e-6, 7, "balanced")
    given = SolverOptions.resolve("fast", tol=1e-4)  # a tol of its own is reported as given
    assert given.for_report() == given
    assert SolverOptions.preset("precise").for_report() == SolverOptions.preset("precise")


@pytest.mark.parametrize("kwargs, option", [({"accuracy": "sloppy"}, "accuracy"), ({"tol": 0.0}, "tol"),
                                            ({"max_iter": 0}, "max_iter"), ({"max_iter": 2.5}, "max_iter")])
def test_bad_options_name_the_option_and_are_value_errors(kwargs, option):
    with pytest.raises(SolverOptionsError) as info:
        SolverOptions.resolve(**kwargs)
    assert info.value.option == option and isinstance(info.value, (ValueError, tenslab.TenslabError))
    assert "--" not in str(info.value)  # a library message: the CLI adds its flag names


def test_options_reach_the_solver(six):
    d = six.d_neutral.copy()
    d[0] -= 0.05
    loose = relax(six, d, options=SolverOptions.preset("fast"))
    tight = relax(six, d, options=SolverOptions.preset("precise"))
    assert loose.tol == 1e-3 and tight.tol == 1e-9 and tight.max_iter == 100_000
    assert tight.residual[0] < 1e-9 and tight.iterations[0] > loose.iterations[0]


def test_model_with_an_in_robot_calibration_predicts_at_true_lengths(tmp_path, six):
    """Against the calibration's parts applied by hand: springs from the file, and the
    commanded lengths corrected by its zero offsets and gains (docs/calibration.md)."""
    rng = np.random.default_rng(1)
    shift, factor, gain = (rng.uniform(-3e-3, 3e-3, six.n_edges), rng.uniform(0.95, 1.05, six.n_edges),
                           rng.uniform(-0.01, 0.01, six.n_edges))
    fit = fake_fit(six, shift, factor, gain)
    save_calibration(in_robot_document(fit), tmp_path / "cal.toml")
    model = tenslab.Model.load("six-rod", calibration=tmp_path / "cal.toml", options=SolverOptions.preset("precise"))
    d = six.d_neutral - 0.02
    true_d = d + (fit.rest - fit.prior.l0_sum) + gain * (d - fit.d_ref)
    k = six.k_eff * factor
    by_hand = relax(six, true_d, tol=1e-9, max_iter=100_000, k_eff=k, l0_sum=fit.prior.l0_sum).lengths
    np.testing.assert_allclose(model.physical.k_eff, k, rtol=1e-12)
    np.testing.assert_allclose(model.relax(d, commanded=True).lengths, by_hand, atol=1e-9)
    assert model.manifest_entry()["sha256"] == model.calibration.sha256
    assert model.robot.name == "six-rod"  # the nominal robot stays beside the calibrated one


def test_model_replays_and_scores_like_the_parts(six):
    from tenslab.policies import load_policy
    from tenslab.policies.replay import replay
    model = tenslab.Model.load(six)
    assert model.replay("table2-mgmc-co").value == pytest.approx(replay(load_policy("table2-mgmc-co")).value,
                                                                 abs=1e-12)
    rep = model.replay("table2-mgmc-co")
    assert model.heuristic(rep.result.positions, base=rep.policy.base, axis=rep.policy.axis).value[0] == \
        pytest.approx(rep.value, abs=1e-12)
    with pytest.raises(tenslab.InvalidValue, match="unknown scene"):
        tenslab.Model.load(six, scene="water")


def test_import_tenslab_is_cheap_and_lists_the_api():
    code = ("import sys, tenslab; assert 'numpy' not in sys.modules, 'numpy imported'; "
            "import pydoc; text = pydoc.render_doc(tenslab); "
            "assert all(n in text for n in ('Model', 'SolverOptions', 'load_experiment', 'connect')); print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
    for name in tenslab.__all__:
        assert getattr(tenslab, name) is not None


def test_error_hierarchy():
    from tenslab.drivers import DriverError, LinkTimeout
    from tenslab.runner import RunStopped
    assert not issubclass(tenslab.TenslabError, ValueError)
    assert issubclass(LinkTimeout, DriverError) and issubclass(LinkTimeout, OSError)
    assert issubclass(DriverError, tenslab.TenslabError) and issubclass(RunStopped, tenslab.TenslabError)
    with pytest.raises(ValueError):  # a bad edge name: a TenslabError that is also a ValueError
        tenslab.load_robot("six-rod").parse_edge("1-3")


def test_the_runners_duck_types_follow_their_protocols():
    from tenslab.calibration.record import DriverMeasurer, Measurer
    from tenslab.calibration.synthetic import SolverMeasurer
    from tenslab.runner import protocols
    from tenslab.runner.dashboard import Dashboard
    from tenslab.runner.executor import MemoryJournal
    from tenslab.runner.progress import Progress
    from tenslab.runner.robot import DriverRobot
    from tenslab.runner.store import RunFolder
    assert issubclass(MemoryJournal, protocols.Journal) and issubclass(RunFolder, protocols.Journal)
    assert issubclass(Progress, protocols.Sink) and issubclass(Dashboard, protocols.Sink)
    assert issubclass(DriverRobot, protocols.Robot)
    assert not issubclass(Progress, protocols.Robot)  # the check can fail
    assert issubclass(DriverMeasurer, Measurer) and issubclass(SolverMeasurer, Measurer)
