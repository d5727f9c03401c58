"""The runner: experiments replayed step by step (plan, executor), run folders, report, rerun dashboard.

    >>> from tenslab.runner import start, resume, dry_run, RunFolder
"""

from .._lazy import lazy_exports

_EXPORTS = {
    "start": ".session", "resume": ".session", "dry_run": ".session", "Outcome": ".session",
    "RunFolder": ".store", "RunFolderError": ".store", "list_runs": ".store",
    "RunStopped": ".stops", "Predictor": ".predict", "Prediction": ".predict", "build_report": ".report",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
__all__ = sorted(_EXPORTS)
