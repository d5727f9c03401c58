"""A relaxation's outcome codes, shared by the compiled kernel and the numpy path (no numba here)."""

CONVERGED, MAX_ITER, DIVERGED, NOT_FINITE = 0, 1, 2, 3
