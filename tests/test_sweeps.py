"""Design sweeps (tenslab/sweeps): sweep files, designs, and runs in one process and on Dask.

The Dask tests start real clusters on 127.0.0.1 (a LocalCluster, and a `dask scheduler`
with `dask worker` processes started here and stopped at the end); the sweeps are tiny.
"""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from tenslab.cli import main
from tenslab.errors import TenslabError
from tenslab.sweeps import load_sweep, read_rows, run_sweep
from tenslab.sweeps.run import DONE, FAILED, execute, jobs
from tenslab.sweeps.tasks import Task

TINY = """
[sweep]
name = "tiny"
robot = "six-rod"
accuracy = "fast"
[parameters]
"spring.k_N_per_m" = { values = [600.0, 1200.0] }
[[tasks]]
kind = "greedy"
step = "CO"
[[tasks]]
kind = "mgmc"
step = "CO"
generations = 2
samples = 30
delta_m = 0.01
seeds = [3]
"""
TIMING = ["seconds", "task_seconds", "worker"]  # what may differ between runs of the same sweep


def spec(tmp_path, text=TINY, name="tiny.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def results(folder):
    return read_rows(folder).drop(columns=TIMING)


# -- sweep files -----------------------------------------------------------------------------------
def test_grid_is_every_combination_in_file_order(tmp_path):
    text = TINY.replace('"spring.k_N_per_m" = { values = [600.0, 1200.0] }',
                        '"spring.k_N_per_m" = { from = 300.0, to = 3000.0, steps = 4 }\n'
                        '"actuation.min_m" = { values = [0.2, 0.22] }')
    sweep = load_sweep(spec(tmp_path, text))
    assert sweep.parameters == ("spring.k_N_per_m", "actuation.min_m")
    assert [d["spring.k_N_per_m"] for d in sweep.designs] == [300.0, 300.0, 1200.0, 1200.0, 2100.0, 2100.0, 3000.0, 3000.0]
    assert [d["actuation.min_m"] for d in sweep.designs] == [0.2, 0.22] * 4
    assert [t.label for t in sweep.tasks] == ["greedy-CO", "mgmc-CO-2x30-delta1cm-seed3"]
    assert len(jobs(sweep)) == 16


def test_latin_hypercube_is_seeded_and_stratified(tmp_path):
    text = TINY.replace('"spring.k_N_per_m" = { values = [600.0, 1200.0] }',
                        '"spring.k_N_per_m" = { from = 300.0, to = 3000.0, scale = "log" }\n'
                        '"spring.l0_m" = { from = 0.03, to = 0.05 }\n'
                        '[sampling]\nmethod = "latin-hypercube"\nsamples = 8\nseed = 5')
    a, b = load_sweep(spec(tmp_path, text)), load_sweep(spec(tmp_path, text, "again.toml"))
    assert a.designs == b.designs and len(a.designs) == 8
    l0 = np.array([d["spring.l0_m"] for d in a.designs])
    k = np.array([d["spring.k_N_per_m"] for d in a.designs])
    # one sample in each eighth of the range (log range for k): what makes it a Latin hypercube
    assert sorted(np.floor((l0 - 0.03) / 0.02 * 8).astype(int)) == list(range(8))
    assert sorted(np.floor(np.log(k / 300.0) / np.log(10.0) * 8).astype(int)) == list(range(8))
    other = load_sweep(spec(tmp_path, text.replace("seed = 5", "seed = 6"), "other.toml"))
    assert other.designs != a.designs


def test_design_robot_changes_what_the_parameters_name(tmp_path, six):
    text = TINY.replace('"spring.k_N_per_m" = { values = [600.0, 1200.0] }',
                        '"robot.rod_length_m" = { values = [0.5] }\n"spring_overrides.1-5.k_N_per_m" = { values = [900.0] }')
    robot = load_sweep(spec(tmp_path, text)).design_robot(0)
    assert robot.rod_length == 0.5
    assert np.allclose(robot.initial_positions, six.initial_positions * 0.5 / 0.65)
    e = six.parse_edge("1-5")
    assert np.all(robot.spring_k[e] == 900.0) and np.all(np.delete(robot.spring_k, e, axis=0) == 1193.0)


def test_uniform_stiffness_scales_energy_not_shape(tmp_path, six):
    """Independent reference: scaling every k by c scales every force by c, so the equilibrium
    (PAPER.md eqs 9-14) is the same shape and the energy (eq 15) is c times larger."""
    from tenslab.relax import relax
    sweep = load_sweep(spec(tmp_path))
    soft, stiff = sweep.design_robot(0), sweep.design_robot(1)  # 600 and 1200 N/m
    d = six.d_neutral.copy()
    d[:4] = six.d_min[:4]
    a, b = relax(soft, d, tol=1e-9, max_iter=100_000), relax(stiff, d, tol=1e-9, max_iter=100_000)
    assert np.allclose(a.positions, b.positions, atol=1e-7)
    assert b.energy_springs[0] == pytest.approx(2.0 * a.energy_springs[0], rel=1e-6)


BAD = [
    ('robot = "six-rod"', 'robot = "seven-rod"', "sweep.robot"),
    ('accuracy = "fast"', 'accuracy = "quick"', "fast, balanced, precise"),
    ('"spring.k_N_per_m"', '"spring.k"', "unknown parameter 'spring.k' (allowed: spring.k_N_per_m"),
    ('"spring.k_N_per_m"', '"robot.total_mass_kg"', "dynamic roll"),
    ('"spring.k_N_per_m"', '"spring_overrides.1-2.k_N_per_m"', "is not a cable"),
    ('{ values = [600.0, 1200.0] }', '{ from = 600.0, to = 100.0, steps = 3 }', "needs from < to"),
    ('{ values = [600.0, 1200.0] }', '{ from = 600.0, to = 1200.0 }', "steps': missing"),
    ('{ values = [600.0, 1200.0] }', '{ values = [600.0, -5.0] }', "design 1"),
    ('kind = "greedy"', 'kind = "annealing"', "'annealing' is not one of greedy, mgmc"),
    ('step = "CO"', 'step = "PD"', "not a step type of six-rod (CO, OC, OO)"),
    ('step = "CO"', 'step = "CO"\naccuracy = "exact"', "accuracy: 'exact' is not one of fast, balanced, precise"),
    ("samples = 30", "samples = 0", "samples: 0 is outside the physical range 1 .. 1000000"),
    ("generations = 2", "generations = 1000000000", "generations: 1000000000 is outside the physical range 1 .. 10000"),
    ("seeds = [3]", "seeds = [-1]", "seeds: -1 is outside the physical range 0 .. 4294967295"),
    ("seeds = [3]", "seeds = [3, 3]", "repeats a seed"),
    ("delta_m = 0.01", "delta_cm = 1", "delta_cm: unknown key (allowed: kind, step, generations"),
    ('name = "tiny"', 'name = "tiny"\nworkers = 3', "sweep.workers': unknown key"),
]


@pytest.mark.parametrize("old,new,message", BAD)
def test_bad_sweep_file_one_line_error(tmp_path, old, new, message):
    assert old in TINY
    path = spec(tmp_path, TINY.replace(old, new, 1))
    with pytest.raises(TenslabError, match=None) as info:
        load_sweep(path)
    assert message in str(info.value) and str(path) in str(info.value)
    result = CliRunner().invoke(main, ["sweep", str(path), "--workers", "0", "--out", str(tmp_path / "out")])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1 and message in result.output


def test_sampling_keys_are_checked(tmp_path):
    path = spec(tmp_path, TINY + '[sampling]\nmethod = "sobol"\n')
    with pytest.raises(TenslabError, match="sampling.method': 'sobol' is not one of grid, random, latin-hypercube"):
        load_sweep(path)
    path = spec(tmp_path, TINY + '[sampling]\nmethod = "random"\nsamples = 3\nseed = 1\n')
    with pytest.raises(TenslabError, match='needs sampling.method = "grid"'):
        load_sweep(path)


# -- running ---------------------------------------------------------------------------------------
def test_in_process_run_resumes_and_refuses_another_sweep(tmp_path):
    sweep = load_sweep(spec(tmp_path))
    out = tmp_path / "out"
    first = run_sweep(sweep, out)
    assert (first.total, first.done, first.failed, first.skipped) == (4, 4, 0, 0)
    rows = results(out)
    assert (rows["status"] == DONE).all() and rows["replay_converged"].all()
    assert list(rows["spring.k_N_per_m"]) == [600.0, 600.0, 1200.0, 1200.0]
    # a killed sweep has some rows and not others: the rerun computes only the missing ones
    for key in rows["key"][[1, 2]]:
        (out / "results" / f"{key}.parquet").unlink()
    again = run_sweep(sweep, out)
    assert (again.skipped, again.done) == (2, 2)
    pd.testing.assert_frame_equal(results(out), rows)
    assert len(pd.read_parquet(out / "results.parquet")) == 4
    other = load_sweep(spec(tmp_path, TINY.replace("1200.0", "1500.0"), "other.toml"))
    with pytest.raises(TenslabError, match="holds another sweep .*designs"):
        run_sweep(other, out)


def test_a_failing_task_is_recorded_and_the_sweep_goes_on(tmp_path):
    sweep = load_sweep(spec(tmp_path))
    broken = dataclasses.replace(sweep, tasks=(Task("greedy", "XX", ()), *sweep.tasks))  # past the file checks
    out = tmp_path / "out"
    summary = run_sweep(broken, out)
    assert (summary.done, summary.failed) == (4, 2)
    rows = read_rows(out)
    failed = rows[rows["status"] == FAILED]
    assert list(failed["task"]) == ["greedy-XX", "greedy-XX"]
    assert all("XX" in e for e in failed["error"])
    assert run_sweep(broken, out).failed == 2  # failed tasks are tried again on resume


def test_execute_names_the_worker_and_times_the_task(tmp_path):
    job = jobs(load_sweep(spec(tmp_path)))[0]
    row = execute(job, "fast")
    assert row["status"] == DONE and row["worker"] == f"in-process:{os.getpid()}" and row["seconds"] > 0
    assert row["key"] == "design00000-greedy-CO" and row["heuristic_m"] <= 0.0 and row["search_found"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny sweep run in this process: what every cluster must reproduce."""
    folder = tmp_path_factory.mktemp("sweep")
    sweep = load_sweep(spec(folder))
    run_sweep(sweep, folder / "one")
    return sweep, results(folder / "one")


def test_local_cluster_gives_the_in_process_results(tmp_path, reference):
    from distributed import Client, LocalCluster
    sweep, expected = reference
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster, Client(cluster) as client:
        summary = run_sweep(sweep, tmp_path / "local", client)
    assert summary.workers == 2 and summary.done == 4
    pd.testing.assert_frame_equal(results(tmp_path / "local"), expected)
    assert all(w.startswith("tcp://127.0.0.1:") for w in read_rows(tmp_path / "local")["worker"])


DASK = str(Path(sys.executable).with_name("dask"))


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """A real `dask scheduler` and two `dask worker` processes on 127.0.0.1, stopped afterwards."""
    file = tmp_path_factory.mktemp("dask") / "scheduler.json"
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(file)], **quiet)]
    try:
        for _ in range(300):
            if file.exists() and file.stat().st_size:
                break
            time.sleep(0.1)
        address = json.loads(file.read_text())["address"]
        # --no-nanny: the worker is the process itself, so a test can kill it outright
        workers = [subprocess.Popen([DASK, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                     "--host", "127.0.0.1"], **quiet) for _ in range(2)]
        procs += workers
        from distributed import Client
        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
            yield address, client, workers
    finally:
        for p in procs:  # nothing to save: stop at once
            p.kill()
            p.wait(10)


def test_scheduler_and_workers_give_the_in_process_results(tmp_path, scheduler, reference):
    address, client, _ = scheduler
    sweep, expected = reference
    summary = run_sweep(sweep, tmp_path / "remote", client)
    assert summary.where == address and summary.workers == 2 and summary.done == 4
    pd.testing.assert_frame_equal(results(tmp_path / "remote"), expected)


def test_killing_a_worker_loses_no_finished_result(tmp_path, scheduler):
    """Runs after the test above on the same cluster: one of its workers is killed mid-sweep."""
    _, client, workers = scheduler
    text = TINY.replace("[600.0, 1200.0]", "[400.0, 600.0, 800.0, 1000.0, 1200.0, 1400.0]").replace(
        "generations = 2\nsamples = 30", "generations = 6\nsamples = 200")
    sweep = load_sweep(spec(tmp_path, text))
    out = tmp_path / "out"
    seen = {}

    def kill_after_first_rows():
        folder = out / "results"
        while not (folder.exists() and len(list(folder.glob("*.parquet"))) >= 2):
            time.sleep(0.02)
        seen.update({p.name: p.read_bytes() for p in folder.glob("*.parquet")})
        workers[0].send_signal(signal.SIGKILL)

    killer = threading.Thread(target=kill_after_first_rows)
    killer.start()
    summary = run_sweep(sweep, out, client)
    killer.join()
    assert workers[0].wait(5) == -signal.SIGKILL
    assert (summary.done, summary.failed) == (12, 0)
    for name, data in seen.items():  # rows finished before the kill are there, unchanged
        assert (out / "results" / name).read_bytes() == data
    rows = read_rows(out)
    assert (rows["status"] == DONE).all() and len(rows) == 12


def test_cli_run_and_report(tmp_path):
    path, out = spec(tmp_path), tmp_path / "out"
    ran = CliRunner().invoke(main, ["sweep", str(path), "--workers", "0", "--out", str(out), "--json"])
    assert ran.exit_code == 0, ran.output
    summary = json.loads(ran.stdout)
    assert (summary["tasks"], summary["done"], summary["failed"], summary["scheduler"]) == (4, 4, 0, "in-process")
    assert "sweep: 4/4 tasks (4 done, 0 failed)" in ran.stderr  # progress goes to stderr
    again = json.loads(CliRunner().invoke(main, ["sweep", str(path), "--workers", "0", "--out", str(out), "--json"]).stdout)
    assert (again["skipped_done_before"], again["done"]) == (4, 0)

    shown = CliRunner().invoke(main, ["sweep", "report", str(out), "--json"])
    assert shown.exit_code == 0, shown.output
    report = json.loads(shown.stdout)
    rows = read_rows(out)
    greedy = rows[rows["kind"] == "greedy"]
    best = next(b for b in report["best"] if b["search"] == "greedy-CO" and b["criterion"] == "actuation_energy_J")
    assert best["value"] == greedy["actuation_energy_J"].min()
    assert best["parameters"]["spring.k_N_per_m"] == 600.0  # energy grows with k, eq 15
    plot = Path(report["plots"][0])
    assert plot.name == "spring.k_N_per_m.png" and plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = CliRunner().invoke(main, ["sweep", "report", str(out)]).output
    assert "greedy-CO: best design per criterion" in text and "lowest actuation_energy_J" in text


def test_report_of_a_folder_that_is_no_sweep(tmp_path):
    result = CliRunner().invoke(main, ["sweep", "report", str(tmp_path)])
    assert result.exit_code == 1 and "not a sweep folder" in result.output and len(result.output.splitlines()) == 1


def test_the_shipped_stiffness_example():
    sweep = load_sweep("stiffness")
    ks = [d["spring.k_N_per_m"] for d in sweep.designs]
    assert ks[0] == 300.0 and ks[-1] == 3000.0 and 1193.0 in ks  # the paper's k (PAPER.md, six-rod)
    assert [t.label for t in sweep.tasks] == ["greedy-CO-balanced", "mgmc-CO-30x500-delta1cm-seed1",
                                              "mgmc-CO-30x500-delta1cm-seed2"]


def test_random_samples_lie_in_their_ranges(tmp_path):
    text = TINY.replace('"spring.k_N_per_m" = { values = [600.0, 1200.0] }',
                        '"spring.k_N_per_m" = { from = 300.0, to = 3000.0 }\n'
                        '[sampling]\nmethod = "random"\nsamples = 20\nseed = 2')
    k = np.array([d["spring.k_N_per_m"] for d in load_sweep(spec(tmp_path, text)).designs])
    assert len(k) == 20 and k.min() >= 300.0 and k.max() < 3000.0 and len(set(k)) == 20


ROLL = """
[sweep]
name = "roll"
robot = "six-rod"
accuracy = "fast"
[parameters]
"robot.rod_mass_kg" = { values = [0.3, 0.6] }
"payload_kg" = { values = [0.0, 1.0] }
[[tasks]]
kind = "roll"
step = "CO"
ramp_s = 1.0
settle_s = 1.0
"""


def test_roll_task_sweeps_mass_and_payload_on_the_plant(tmp_path):
    """A roll task steps greedy's policy on the MuJoCo plant with the design's rod mass and payload:
    the plant's centre of mass must come from the design (checked on the plant itself) and the
    step must leave the start base, as greedy's quasi-static prediction says (PAPER.md Table 2)."""
    from tenslab.physics import Plant, PlantOptions
    sweep = load_sweep(spec(tmp_path, ROLL))
    assert [t.label for t in sweep.tasks] == ["roll-CO-ramps1-settles1"]
    heavy = sweep.design_robot(2)  # rod mass 0.6 kg, payload 0
    assert heavy.rod_mass == pytest.approx(0.6) and heavy.total_mass == pytest.approx(0.6 * len(heavy.rods))
    plant = Plant(heavy, heavy.d_neutral, PlantOptions(payload_kg=1.0))
    assert plant.model.body_mass.sum() == pytest.approx(0.6 * 6 + 1.0)
    job = next(j for j in jobs(sweep) if j.design == 3)  # 0.6 kg rods and a 1 kg payload
    row = execute(job, sweep.accuracy)
    assert row["status"] == DONE, row["error"]
    assert row["payload_kg"] == 1.0 and row["robot.rod_mass_kg"] == 0.6
    assert row["roll_rolls"] >= 1 and row["roll_sequence"].startswith("C")
    assert 0.05 < row["roll_distance_m"] < 1.0  # a step of a ~0.3 m robot travels some cm, not metres
    assert row["roll_max_tension_N"] > 0 and row["roll_sim_seconds"] >= 2.0


def test_mass_is_a_parameter_only_with_a_roll_task(tmp_path):
    no_roll = TINY.replace('"spring.k_N_per_m"', '"payload_kg"')
    with pytest.raises(TenslabError, match="only a dynamic roll task uses it"):
        load_sweep(spec(tmp_path, no_roll))
    bad = ROLL.replace("ramp_s = 1.0", "ramp_s = 0.0")
    with pytest.raises(TenslabError, match=r"tasks\[0\].*ramp_s: 0.0 is outside the physical range 0.01 .. 600 s"):
        load_sweep(spec(tmp_path, bad))
    negative = ROLL.replace("[0.0, 1.0]", "[0.0, -1.0]")
    with pytest.raises(TenslabError, match="payload_kg = -1.0 is outside the physical range 0 .. 100 kg"):
        load_sweep(spec(tmp_path, negative))


def test_ctrl_c_says_interrupted_and_how_to_resume(tmp_path):
    """A Ctrl-C'd sweep exits 130 naming what it kept and the command that resumes it (issue 22 item 7)."""
    path = spec(tmp_path, TINY.replace("[600.0, 1200.0]", "[300.0, 600.0, 900.0, 1200.0, 1500.0, 1800.0]"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "tenslab", "sweep", str(path), "--workers", "0", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not list((out / "results").glob("*.parquet")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "sweep tiny interrupted" in stderr
    assert f"resume with: tenslab sweep {path} --out {out} --workers 0" in stderr
    assert "Traceback" not in stderr and stdout == ""
    kept = len(read_rows(out))
    assert 1 <= kept < 12
    again = CliRunner().invoke(main, ["sweep", str(path), "--workers", "0", "--out", str(out), "--json"])
    assert again.exit_code == 0, again.output
    assert json.loads(again.stdout)["skipped_done_before"] == kept
