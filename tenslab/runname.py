"""A run's name and the run folder's error: shared by the experiments (which name their runs)
and the runner (which makes the folders), so it lives below both (docs/architecture.md).
`tenslab.runner.store` re-exports both names."""

from __future__ import annotations

import re

from .errors import TenslabError

RUN_NAME_CHARS = "letters, digits, '-', '_' and '.' (not first), at most 100 characters"


class RunFolderError(TenslabError):
    """A run folder is missing, not a run folder, damaged, or busy."""


def check_run_name(name: str) -> str:
    """A run's name becomes part of its folder's name: nothing that could leave the runs folder."""
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}", name):
        raise RunFolderError(f"run name {name!r} is not allowed: use {RUN_NAME_CHARS} "
                             f"(e.g. \"table3-bench-2\")")
    return name
