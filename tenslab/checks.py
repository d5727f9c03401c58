"""The one wording of two input checks every file format and option shares: a number outside
its physical range, and a key no format knows.

Each format keeps its ranges in one table of its own (experiment keys: experiments/schema.py;
sim:// options: sim/config.py; CLI options: cli/ranges.py; robot files: robots/validate.py;
calibration files: calibration/files.py; sweeps: sweeps/spec.py); this module only checks a
value against a range and says so in the same words everywhere, the range in the message.
"""

from __future__ import annotations

import math


def show(value) -> str:
    """A value as the person gave it (repr: exact for a number), cut to 60 characters."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def outside(value, low, high, unit: str = "") -> str | None:
    """Why `value` is not a finite number in [low, high] (None when it is); the value exactly,
    the range short."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if number and math.isfinite(value) and low <= value <= high:
        return None
    return f"{show(value)} is outside the physical range {_short(low)} .. {_short(high)}{' ' + unit if unit else ''}"


def _short(bound) -> str:
    return str(bound) if isinstance(bound, int) else f"{bound:g}"


def check_keys(table: dict, allowed, prefix: str, fail) -> None:
    """`fail(key, why)` for the first key of `table` not in `allowed`: a misspelt key is refused
    by name, never ignored (experiment, robot and sweep files)."""
    for key in table:
        if key not in allowed:
            fail(f"{prefix}{key}", f"unknown key (allowed: {', '.join(allowed)})")
