"""Issue 13's figures, each beside its anchor measured in the same run (ratios are what count).

    python benchmarks/issue13.py [--repeats 5] [--skip-run] [--sections 1,2,3,4,5]

1. batch of 500, tol 1e-6 N, per sample: tenslab's `relax` vs the lane-SIMD anchor
   (benchmarks/lane_anchor.py), both robots, with a check that both give the same shapes;
   and the switch point between the per-sample and the lane kernel, by batch size;
2. one warm six-rod solve (Table 2 policy): `relax` (and the kernel call inside it) vs both
   anchors: the issue's, one musclepy 1.1.0 solve (benchmarks/musclepy_anchor.py; musclepy is
   not a tenslab dependency: `pip install musclepy==1.1.0` to measure it), and one plain numpy
   DR solve (tenslab.relax.literal, docs/paper.md's scheme), always;
3. the CLI: `tenslab --help` and `tenslab relax --policy table2-mgmc-co --json` as whole
   processes vs `python -c "import numpy"` (medians, bests and CPU times), beside numba's floor:
   `import numba`, and `import numba` plus loading one trivial function from numba's cache;
4. `tenslab search mgmc` six-rod CO 30 x 500 per relaxation (the full run minus a 1 x 500
   run, which loads the same kernels) vs the same search inside Python, and vs the numpy DR;
5. peak resident memory of `tenslab run` (Table 3 on the simulated six-rod), the MGMC run
   and a 10,000-sample batch, each a process of its own.

Wall-time medians of interleaved repeats (the machine is shared: absolute times drift).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import musclepy_anchor  # noqa: E402
from lane_anchor import anchor_relax  # noqa: E402

from tenslab.relax import kernel, relax, solver  # noqa: E402
from tenslab.relax.scene import tables  # noqa: E402
from tenslab.robots import load_robot  # noqa: E402

PY = sys.executable
TENSLAB = [PY, "-m", "tenslab.cli"]


def interleaved(fns: dict, repeats: int) -> dict:
    """Median wall seconds of each callable, the callables taking turns (after one warm-up each)."""
    for fn in fns.values():
        fn()
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: float(np.median(t)) for name, t in times.items()}


def kernel_call(robot, d, fn, tol=1e-6):
    """A callable running kernel function `fn` on the batch as `relax` would (form-finding)."""
    n = len(d)
    rods, edges, _, _ = tables(robot, solver.FORM_FINDING)
    # copies (writable, C): ascontiguousarray returns a one-sample broadcast view as it is, read-only,
    # and numba would compile a build of its own for it
    k = np.broadcast_to(robot.k_eff, d.shape).copy()
    rest = np.ascontiguousarray(d + robot.l0_sum)
    rod_length = np.broadcast_to(np.asarray(robot.rod_length, float), (len(robot.rods),)).copy()
    dt = solver.DT_SAFETY * solver.stable_time_step(robot, k)
    args = (rods, edges, k, rest, rod_length, robot.node_mass, dt, tol, solver.DEFAULT_MAX_ITER,
            100 * rod_length.max(), np.zeros(3))

    def run():
        x = np.broadcast_to(robot.initial_positions, (n, robot.n_nodes, 3)).copy()
        out = (np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n))
        if fn is kernel.relax_lanes:
            fn(x, *args, *out, kernel.chunk_lanes(n, numba.get_num_threads()))
        else:
            fn(x, *args, False, *out)
    return run


def batch_figures(repeats, rng):
    print("\n1. batch of 500, tol 1e-6 N, us per sample (wall, 2 threads)")
    print(f"{'robot':<11} {'relax()':>9} {'anchor':>9} {'ratio':>6} {'old per-sample kernel':>22} "
          f"{'max |dx| m':>11} {'same iterations':>16}")
    for name in ("six-rod", "twelve-rod"):
        robot = load_robot(name)
        d = rng.uniform(robot.d_min, robot.d_max, (500, robot.n_edges))
        t = interleaved({"lib": lambda: relax(robot, d), "anchor": lambda: anchor_relax(robot, d, 1e-6),
                         "old": kernel_call(robot, d, kernel.relax_many)}, repeats)
        lib, (x_anchor, it_anchor) = relax(robot, d), anchor_relax(robot, d, 1e-6)
        gap = np.max(np.abs(lib.positions - x_anchor))
        same = bool(np.array_equal(lib.iterations, it_anchor))
        per = {k: v / len(d) * 1e6 for k, v in t.items()}
        print(f"{name:<11} {per['lib']:9.1f} {per['anchor']:9.1f} {per['lib'] / per['anchor']:6.2f} "
              f"{per['old']:22.1f} {gap:11.1e} {str(same):>16}")

    print("\n   switch point (six-rod), us per sample: per-sample kernel on one core (relax_serial) vs "
          f"lanes (relax_lanes, chunks over {numba.get_num_threads()} threads) vs one sample per thread (relax_many)")
    robot = load_robot("six-rod")
    for n in (2, 4, 8, 16, 32, 64, 128):
        d = rng.uniform(robot.d_min, robot.d_max, (n, robot.n_edges))
        t = interleaved({f.__name__: kernel_call(robot, d, f)
                         for f in (kernel.relax_serial, kernel.relax_lanes, kernel.relax_many)},
                        max(repeats, 200 // n))
        best = min(t, key=t.get)
        print(f"   B={n:<4} " + "  ".join(f"{k} {v / n * 1e6:7.1f}" for k, v in t.items()) + f"   fastest: {best}")
    print(f"   relax() uses relax_serial below {kernel.PARALLEL_FROM} samples, relax_lanes from there on")


def single_figures(repeats, with_musclepy=True):
    from tenslab.policies import load_policy
    from tenslab.relax.literal import relax_literal
    policy = load_policy("table2-mgmc-co")
    robot, d = policy.robot, policy.d
    n = max(50, 40 * repeats)
    t = interleaved({"relax": lambda: relax(robot, d)}, n)["relax"]
    kernel_seconds = float(np.median([relax(robot, d).seconds for _ in range(n)]))
    numpy_dr = interleaved({"dr": lambda: relax_literal(robot, d, tol=1e-6, project_rods=True)}, 3)["dr"]
    cpu_relax, cpu_kernel = cpu_per_call(lambda: relax(robot, d), n), cpu_per_call(kernel_call(robot, d[None],
                                                                                       kernel.relax_serial), n)
    print("\n2. one warm six-rod solve (Table 2 policy, tol 1e-6 N)")
    print(f"   relax(): {t * 1e6:.1f} us (the kernel call inside it {kernel_seconds * 1e6:.1f} us, the Python around "
          f"it {(t - kernel_seconds) * 1e6:.1f} us); numpy DR: {numpy_dr * 1e3:.2f} ms; ratio {numpy_dr / t:,.0f}x")
    print(f"   CPU time per call (thread_time, what a loaded machine inflates least): relax() {cpu_relax * 1e6:.1f} us, "
          f"the kernel alone {cpu_kernel * 1e6:.1f} us, so the Python around it {(cpu_relax - cpu_kernel) * 1e6:.1f} us")
    if not with_musclepy:  # section 4 alone needs only the numpy DR
        return numpy_dr
    if not musclepy_anchor.available():
        print("   musclepy (the issue's anchor) is not installed: pip install musclepy==1.1.0, then run this again")
        return numpy_dr
    # pure Python, nothing to warm up but its imports (done by available()); seconds per solve each
    reference = relax(robot, d, tol=1e-9)[0]
    runs = [musclepy_anchor.compare(robot, d, reference=reference) for _ in range(repeats)]
    muscle = float(np.median([r["seconds"] for r in runs]))
    print(f"   musclepy {musclepy_anchor.version()} (the issue's anchor, benchmarks/musclepy_anchor.py), one solve: "
          f"{muscle * 1e3:.0f} ms (median of {repeats}); ratio {muscle / t:,.0f}x (goal >= 20,000x)")
    print(f"   musclepy's model: {musclepy_anchor.describe(runs[0], robot)}")
    return numpy_dr


def cpu_per_call(fn, n) -> float:
    """Mean CPU seconds of this thread per call of `fn` over n calls (after one warm-up)."""
    fn()
    t0 = time.thread_time()
    for _ in range(n):
        fn()
    return (time.thread_time() - t0) / n


# The children run as an installed tenslab does: with bytecode caching (a session that sets
# PYTHONDONTWRITEBYTECODE would have every child compile tenslab's modules from source).
CHILD_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def run_process(cmd, cwd=None, timeout=900):
    """(wall seconds, peak RSS in MB) of one process."""
    seconds, mb, _ = run_process_cpu(cmd, cwd, timeout)
    return seconds, mb


def run_process_cpu(cmd, cwd=None, timeout=900):
    """(wall seconds, peak RSS in MB, CPU seconds user + system) of one process.

    The peak comes from GNU time run as the process's parent: a child forked from this
    (numba-loaded) Python would report this process's peak as its own (Linux carries the
    parent's high-water mark across fork and exec). The CPU time is the figure a loaded
    machine inflates least (waiting for a core is not counted).
    """
    with tempfile.NamedTemporaryFile("r") as out:
        t0 = time.perf_counter()
        subprocess.run(["/usr/bin/time", "-f", "%M %U %S", "-o", out.name, *map(str, cmd)], cwd=cwd, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=timeout, env=CHILD_ENV)
        seconds = time.perf_counter() - t0
        peak_kb, user, system = out.read().split()[-3:]
        return seconds, int(peak_kb) / 1024.0, float(user) + float(system)


def median_process(cmd, repeats, cwd=None):
    runs = [run_process(cmd, cwd) for _ in range(repeats)]
    return float(np.median([r[0] for r in runs])), max(r[1] for r in runs)


def process_table(cmds: dict, repeats: int) -> dict:
    """{name: (median wall, best wall, best CPU)} of each command, the commands taking turns."""
    runs = {name: [] for name in cmds}
    for _ in range(repeats):
        for name, cmd in cmds.items():
            runs[name].append(run_process_cpu(cmd))
    return {name: (float(np.median([r[0] for r in rs])), min(r[0] for r in rs), min(r[2] for r in rs))
            for name, rs in runs.items()}


def cli_figures(repeats):
    relax_cmd = TENSLAB + ["relax", "--policy", "table2-mgmc-co", "--json"]
    run_process(relax_cmd)  # fills the numba cache if empty
    with tempfile.TemporaryDirectory() as tmp:
        # numba's floor: its import, and its import plus loading one trivial function from its
        # disk cache (which first installs every lowering registry, scipy.linalg among them)
        Path(tmp, "one_cached.py").write_text("from numba import njit\n\n\n@njit(cache=True)\n"
                                              "def add(a, b):\n    return a + b\n")
        cached_fn = [PY, "-c", f"import sys; sys.path.insert(0, {tmp!r}); import one_cached; one_cached.add(1.0, 2.0)"]
        run_process(cached_fn)  # compiles it once
        t = process_table({"pass": [PY, "-c", "pass"], "numpy": [PY, "-c", "import numpy"],
                           "help": TENSLAB + ["--help"], "numba": [PY, "-c", "import numba"],
                           "numba+1": cached_fn, "relax": relax_cmd}, repeats)
    _, relax_mb = run_process(relax_cmd)
    numpy_med, numpy_best, numpy_cpu = t["numpy"]
    print(f"\n3. the CLI, whole processes (numba cache warm; {repeats} runs each, taking turns): "
          "wall median / wall best / CPU best, and each against python -c 'import numpy'")
    labels = {"pass": "python -c pass", "numpy": "python -c 'import numpy'", "help": "tenslab --help (goal < 150 ms)",
              "numba": "python -c 'import numba' (floor)", "numba+1": "import numba + 1 cached function (floor)",
              "relax": "tenslab relax --policy table2-mgmc-co --json (goal <= 4x)"}
    for name, label in labels.items():
        med, best, cpu = t[name]
        print(f"   {label:<58} {med * 1e3:6.0f} / {best * 1e3:6.0f} / {cpu * 1e3:6.0f} ms   "
              f"{med / numpy_med:4.1f}x / {best / numpy_best:4.1f}x / {cpu / numpy_cpu:4.1f}x")
    floor, relax_cpu = t["numba+1"][2], t["relax"][2]
    print(f"   relax beyond numba's floor: {(relax_cpu - floor) * 1e3:.0f} ms of {relax_cpu * 1e3:.0f} ms (CPU bests); "
          f"peak RSS {relax_mb:.0f} MB; PYTHONDONTWRITEBYTECODE in this session: "
          f"{'set (children run without it)' if 'PYTHONDONTWRITEBYTECODE' in os.environ else 'not set'}")


def mgmc_figures(numpy_dr, repeats):
    from tenslab.policies.mgmc import mgmc
    from tenslab.relax.options import SolverOptions
    robot = load_robot("six-rod")
    options = SolverOptions.preset("fast")  # the CLI's default for mgmc
    inside = interleaved({"m": lambda: mgmc(robot, "CO", generations=30, samples=500, delta=0.01, seed=1,
                                            options=options)},
                         repeats)["m"]
    with tempfile.TemporaryDirectory() as tmp:
        def cli(g, s):
            return TENSLAB + ["search", "mgmc", "--robot", "six-rod", "--step", "CO", "--generations", str(g),
                              "--samples", str(s), "--seed", "1", "--out", str(Path(tmp) / f"m{g}x{s}"), "--json"]
        tiny, _ = median_process(cli(1, 10), repeats)
        small, _ = median_process(cli(1, 500), repeats)
        full, _ = median_process(cli(30, 500), repeats)
    # The baseline is a 1 x 500 run: it loads the same (parallel) kernel as the full run. A 1 x 10
    # run loads only the serial one, and the parallel kernel's one-off load (machine code from
    # the disk cache, numba's thread pool) would be counted as a cost per relaxation.
    per_cli = (full - small) / (15000 - 500)
    print("\n4. tenslab search mgmc six-rod CO 30 x 500, accuracy fast, per relaxation")
    print(f"   one-off in the CLI: a 1 x 500 run {small:.2f} s vs a 1 x 10 run {tiny:.2f} s (the parallel kernel's "
          f"load and 490 relaxations); the issue's old figure divided this by the run's relaxations")
    print(f"   CLI (full run {full:.2f} s minus the 1 x 500 run): {per_cli * 1e6:.1f} us; the search inside "
          f"Python: {inside / 15000 * 1e6:.1f} us (CLI / inside {per_cli / (inside / 15000):.2f}x); numpy DR solve "
          f"{numpy_dr * 1e3:.1f} ms: {numpy_dr / per_cli:,.0f}x (goal >= 1,000x)")


def memory_figures(skip_run):
    code = ("import numpy as np; from tenslab.relax import relax; from tenslab.robots import load_robot; "
            "r = load_robot('six-rod'); n = {n}; "
            "d = np.random.default_rng(0).uniform(r.d_min, r.d_max, (n, r.n_edges)); b = relax(r, d); "
            "b.lengths; b.tensions; list(b)")
    _, base_mb = run_process([PY, "-c", code.format(n=16)])
    _, big_mb = run_process([PY, "-c", code.format(n=10_000)])
    print("\n5. peak resident memory, each a process of its own")
    print(f"   a 10,000-sample six-rod batch (relax, lengths, tensions, list(batch)): {big_mb:.0f} MB "
          f"(the same for 16 samples: {base_mb:.0f} MB, so {(big_mb - base_mb) * 1e3 / 10_000:.1f} kB per sample)")
    with tempfile.TemporaryDirectory() as tmp:
        _, mgmc_mb = run_process(TENSLAB + ["search", "mgmc", "--robot", "six-rod", "--step", "CO", "--generations", "30",
                                            "--samples", "500", "--out", str(Path(tmp) / "m"), "--json"])
    _, numpy_mb = run_process([PY, "-c", "import numpy"])
    print(f"   tenslab search mgmc six-rod CO 30 x 500: {mgmc_mb:.0f} MB (python -c 'import numpy': {numpy_mb:.0f} MB)")
    if skip_run:
        print("   tenslab run: skipped (--skip-run)")
        return
    with tempfile.TemporaryDirectory() as tmp:
        try:
            seconds, run_mb = run_process(TENSLAB + ["run", "--runs-dir", tmp, "-q"], timeout=600)
            print(f"   tenslab run (Table 3, simulated six-rod): {run_mb:.0f} MB ({seconds:.0f} s)")
        except (subprocess.TimeoutExpired, subprocess.CalledProcessError) as exc:
            print(f"   tenslab run: not measured ({exc})")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-run", action="store_true", help="Do not measure `tenslab run` (it drives the sim).")
    parser.add_argument("--sections", default="1,2,3,4,5", help="Which of the figures (1-5) to measure.")
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}, numba threads: {numba.get_num_threads()}, repeats: {args.repeats} "
          f"(medians, interleaved); load average {os.getloadavg()[0]:.1f}")
    rng = np.random.default_rng(2024)
    sections = {int(n) for n in args.sections.split(",")}
    if 1 in sections:
        batch_figures(args.repeats, rng)
    if 2 in sections or 4 in sections:
        numpy_dr = single_figures(args.repeats, with_musclepy=2 in sections)
    if 3 in sections:
        cli_figures(args.repeats)
    if 4 in sections:
        mgmc_figures(numpy_dr, max(1, args.repeats // 2))
    if 5 in sections:
        memory_figures(args.skip_run)


if __name__ == "__main__":
    main()
