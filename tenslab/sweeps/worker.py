"""What a Dask worker does once before its first sweep task: load the compiled kernel.

On one machine every worker reads the same numba disk cache (the package's __pycache__,
or NUMBA_CACHE_DIR), so loading takes seconds; a worker whose cache is empty compiles the
kernel once (37x longer: benchmarks/sweep.py measured 6.0 s against 224 s on a loaded
2-core machine) and caches it for the next.
"""

from __future__ import annotations

import time

from distributed.diagnostics.plugin import WorkerPlugin


class WarmKernel(WorkerPlugin):
    name = "tenslab-warm-kernel"
    idempotent = True  # registered by every sweep on the cluster: once per worker is enough

    def setup(self, worker):
        worker.log_event("tenslab-warm-kernel", {"seconds": warm_kernel()})


def warm_kernel() -> float:
    """Relax the six-rod once, serial and batched, so both kernels are loaded (or compiled). Seconds."""
    import numpy as np

    from ..relax import relax
    from ..robots import load_robot
    t0 = time.perf_counter()
    robot = load_robot("six-rod")
    relax(robot, robot.d_neutral)
    relax(robot, np.stack([robot.d_neutral, robot.d_max]))
    return time.perf_counter() - t0
