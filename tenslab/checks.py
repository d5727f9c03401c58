"""The one wording of two input checks every file format and option shares: a number outside
its physical range, and a key no format knows.

Each format keeps its ranges in one table of its own (experiment keys: experiments/schema.py;
sim:// options: sim/config.py; CLI options: cli/common.py; robot files: robots/validate.py;
calibration files: calibration/files.py; sweeps: sweeps/spec.py); this module only checks a
value against a range and says so in the same words everywhere, the range in the message.
"""

from __future__ import annotations

import math


def show(value) -> str:
    """A number as a person reads it (ints whole, floats short); anything else as repr, cut."""
    if isinstance(value, float):
        return f"{value:g}"
    text = str(value) if isinstance(value, int) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def outside(value, low, high, unit: str = "") -> str | None:
    """Why `value` is not a finite number in [low, high] (None when it is)."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if number and math.isfinite(value) and low <= value <= high:
        return None
    return f"{show(value)} is outside the physical range {show(low)} .. {show(high)}{' ' + unit if unit else ''}"


def check_keys(table: dict, allowed, prefix: str, fail) -> None:
    """`fail(key, why)` for the first key of `table` not in `allowed`: a misspelt key is refused
    by name, never ignored (experiment, robot and sweep files)."""
    for key in table:
        if key not in allowed:
            fail(f"{prefix}{key}", f"unknown key (allowed: {', '.join(allowed)})")
