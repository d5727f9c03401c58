"""Design sweeps on Dask: designs per second, 1 and 2 workers, LocalCluster and a real
`dask scheduler` + `dask worker` on 127.0.0.1, against the same tasks in one process; and what
a worker's first task costs with the numba disk cache shared or empty.

    .venv/bin/python benchmarks/sweep.py [--designs 6] [--repeats 3] [--skip-cold]

One design = a greedy CO search (balanced) + an MGMC CO search (10 x 200, fast) on the
six-rod with another spring stiffness. Times are the median over --repeats of run_sweep's
wall clock (cluster start-up and the kernel warm-up excluded, and printed apart); every
mode runs the same rows, which are checked equal. Dask's own cost per task is measured
apart with no-op tasks. Absolute times on a shared machine are noisy: read the ratios.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SPEC = """
[sweep]
name = "bench"
robot = "six-rod"
accuracy = "fast"
[parameters]
"spring.k_N_per_m" = {{ from = 300.0, to = 3000.0, steps = {designs} }}
[[tasks]]
kind = "greedy"
step = "CO"
accuracy = "balanced"
[[tasks]]
kind = "mgmc"
step = "CO"
generations = 10
samples = 200
delta_m = 0.01
seeds = [1]
"""
TIMING = ["seconds", "task_seconds", "worker"]


def timed_sweep(sweep, folder, repeats, client=None):
    """Median wall time of `repeats` fresh runs of the sweep, and the rows of the last."""
    from tenslab.sweeps import read_rows, run_sweep
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        summary = run_sweep(sweep, Path(f"{folder}-{r}"), client, progress=False, stream=open(os.devnull, "w"))
        times.append(time.perf_counter() - t0)
        assert summary.failed == 0, read_rows(f"{folder}-{r}")["error"].tolist()
    return statistics.median(times), read_rows(f"{folder}-{repeats - 1}")


def noop(i):
    return i


def dask_overhead(client, n=400) -> float:
    """Seconds per task of Dask alone: n no-op tasks submitted and gathered as a sweep does."""
    from distributed import as_completed
    t0 = time.perf_counter()
    for future in as_completed([client.submit(noop, i, pure=False) for i in range(n)]):
        future.result()
    return (time.perf_counter() - t0) / n


def start_scheduler(n_workers, tmp):
    dask = str(Path(sys.executable).with_name("dask"))
    file = Path(tmp) / f"scheduler-{n_workers}.json"
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(file)], **quiet)]
    while not (file.exists() and file.stat().st_size):
        time.sleep(0.1)
    address = json.loads(file.read_text())["address"]
    procs += [subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"],
                               **quiet) for _ in range(n_workers)]
    return address, procs


@contextlib.contextmanager
def local_client(workers):
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=None,
                      silence_logs=50) as cluster, Client(cluster) as client:
        yield client


@contextlib.contextmanager
def scheduler_client(workers, tmp):
    from distributed import Client
    address, procs = start_scheduler(workers, tmp)
    try:
        with Client(address, timeout="30s") as client:
            client.wait_for_workers(workers, timeout=120)
            yield client
    finally:
        for p in procs:
            p.kill()
            p.wait()


def clusters(tmp):
    """(name, context manager giving a Client) for every Dask set-up measured."""
    for workers in (1, 2):
        yield f"LocalCluster, {workers} worker(s)", functools.partial(local_client, workers)
    for workers in (1, 2):
        yield f"dask scheduler + {workers} dask worker(s)", functools.partial(scheduler_client, workers, tmp)


def first_relax_seconds(cache_dir: str | None) -> float:
    """A fresh process's kernel warm-up (tenslab.sweeps.worker.warm_kernel), seconds."""
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir  # an empty cache: what a worker on another machine meets
    code = "from tenslab.sweeps.worker import warm_kernel; print(warm_kernel())"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True, cwd=ROOT)
    return float(out.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-cold", action="store_true", help="skip the empty-cache compile (minutes)")
    args = parser.parse_args()

    import numba
    import pandas as pd

    from tenslab.sweeps import load_sweep

    print(f"cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}; designs: {args.designs} "
          f"(x 2 tasks: greedy CO + MGMC CO 10x200)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(SPEC.format(designs=args.designs))
        sweep = load_sweep(path)
        n = len(sweep.designs)
        timings, rows, overheads = {}, {}, {}

        numba.set_num_threads(1)  # one core, as one Dask worker runs a task
        timings["one process, 1 thread"], rows["one"] = timed_sweep(sweep, Path(tmp) / "one", args.repeats)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        timings[f"one process, {numba.config.NUMBA_NUM_THREADS} numba threads"], _ = timed_sweep(sweep, Path(tmp) / "onep", args.repeats)

        for name, connect in clusters(tmp):
            t0 = time.perf_counter()
            with connect() as client:
                from tenslab.sweeps.worker import WarmKernel
                client.register_plugin(WarmKernel())
                startup = time.perf_counter() - t0
                timings[name], rows[name] = timed_sweep(sweep, Path(tmp) / name.replace(" ", "_"), args.repeats, client)
                overheads[name] = dask_overhead(client)
            print(f"  ({name}: start-up + kernel warm-up {startup:.1f} s)")

        reference = rows["one"].drop(columns=TIMING)
        for frame in rows.values():
            pd.testing.assert_frame_equal(frame.drop(columns=TIMING), reference)
        base = timings["one process, 1 thread"]
        print(f"\n{'mode':<40} {'seconds':>8} {'designs/s':>10} {'time / one process, 1 thread':>29} "
              f"{'Dask ms/task':>13}")
        for name, seconds in timings.items():
            dask_ms = f"{overheads[name] * 1000:13.2f}" if name in overheads else f"{'-':>13}"
            print(f"{name:<40} {seconds:8.2f} {n / seconds:10.3f} {seconds / base:28.2f}x {dask_ms}")
        print(f"(median of {args.repeats} runs each; every mode gave the same rows)")

        per_design = statistics.median(rows["one"].groupby("design")["task_seconds"].sum())
        per_task = statistics.median(rows["one"]["task_seconds"])
        overhead = max(overheads.values())
        print(f"\nper task (one process, 1 thread): median {per_task:.3f} s, per design {per_design:.3f} s; "
              f"Dask's own cost per task <= {overhead * 1000:.1f} ms ({overhead / per_task:.2%} of a task)")
        rate64 = 64 / (per_design + 2 * overhead)
        print(f"64 cores (64 one-thread workers, these per-design figures, no contention): ~{rate64:.0f} designs/s, "
              f"{rate64 * 3600:.0f} an hour")

    if not args.skip_cold:
        warm = first_relax_seconds(None)
        with tempfile.TemporaryDirectory() as empty:
            cold = first_relax_seconds(empty)
        print(f"\nkernel warm-up in a fresh process: shared disk cache {warm:.1f} s, empty cache (compiles) "
              f"{cold:.1f} s: {cold / warm:.0f}x")


if __name__ == "__main__":
    main()
