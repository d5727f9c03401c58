"""Actuation policies: the paper's policies as files, the heuristic, and the searches.

    >>> from tenslab.policies import load_policy
    >>> from tenslab.policies.replay import replay      # (or tenslab.replay, tenslab.Model.replay)
    >>> replay(load_policy("table2-mgmc-co")).value      # heuristic on its base, m

The functions named like their modules (replay, greedy, mgmc, primitive) are exported from
`tenslab` itself: here the module of that name would shadow them.
"""

from .._lazy import lazy_exports

_EXPORTS = {
    "Policy": ".files", "PolicyFileError": ".files", "load_policy": ".files", "shipped_policies": ".files",
    "write_policy": ".files", "Replay": ".replay", "Heuristic": ".heuristic", "candidates": ".heuristic",
    "evaluate": ".heuristic", "GreedyResult": ".greedy", "MGMCResult": ".mgmc", "Primitive": ".primitives",
    "SearchSpace": ".space", "search_space": ".space", "Landing": ".stepping", "predict_landing": ".stepping",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
__all__ = sorted(_EXPORTS)
