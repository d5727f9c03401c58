"""Actuation policies: the paper's policies as files, the heuristic, and the searches."""

from .files import Policy, PolicyFileError, load_policy, shipped_policies

__all__ = ["Policy", "PolicyFileError", "load_policy", "shipped_policies"]
