"""The physical range of every numeric command-line option, and the click callback checking it.

Its own module, importing only tenslab.checks and tenslab.errors, because
`tenslab estop` (cli/estop_cmd.py) checks its --timeout and --retries with it and must
start fast; the other commands reach it as cli/common's `in_range`.
"""

from __future__ import annotations

from ..checks import outside
from ..errors import TenslabError

# The physical range of every numeric option (inclusive), in the option's own unit, by flag:
# (low, high, unit). A ramp of 0.01 cm/s moves 10 cm in 17 min; slower is a typo that hangs.
RANGES = {
    "--ramp-speed": (0.01, 100.0, "cm/s"), "--settle": (0.0, 600.0, "s"),
    "--timeout": (0.001, 60.0, "s"), "--retries": (0, 100, ""),
    "--seed": (0, 2**32 - 1, ""), "--repeats": (1, 1000, ""), "--random": (0, 10_000, ""),
    "--holdout-random": (0, 10_000, ""), "--noise": (0.0, 100.0, "mm"), "--port": (0, 65535, ""),  # 0: any free port
    "--l0": (0.01, 50.0, "cm"), "--margin": (0.0, 10.0, "cm"), "--neutral-cm": (0.01, 1000.0, "cm"),
    "--max-evaluations": (1, 10_000_000, ""), "--generations": (1, 10_000, ""), "--samples": (1, 1_000_000, ""),
    "--delta-cm": (0.001, 100.0, "cm"),
}


def in_range(ctx, param, value):
    """click callback: the value within RANGES of its flag, else one line naming flag, value and range."""
    flag = max(param.opts, key=len)
    problem = None if value is None else outside(value, *RANGES[flag])
    if problem:
        raise TenslabError(f"{flag} {problem}")
    return value
