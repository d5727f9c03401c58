"""Geometry the tests compute on their own, from docs/paper.md, to check tenslab's code against."""

import numpy as np


def gcom_margin(x, base, axis=None) -> float:
    """docs/paper.md "The heuristic" written out from scratch: the centre of mass (equal node
    masses) projected along the base's normal into its plane, and its distance to the axis
    (default: the nearest side), positive inside the polygon."""
    x = np.asarray(x, float)
    corners = x[list(base)]
    normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
    normal /= np.linalg.norm(normal)
    g = x.mean(axis=0)
    g = g - np.dot(g - corners[0], normal) * normal
    centre = corners.mean(axis=0)
    sides = [tuple(axis)] if axis is not None else [(base[i], base[(i + 1) % len(base)]) for i in range(len(base))]
    margins = []
    for a, b in sides:
        p, q = x[a], x[b]
        inward = np.cross(normal, q - p)
        inward /= np.linalg.norm(inward)
        inward = inward if np.dot(centre - p, inward) > 0 else -inward
        margins.append(float(np.dot(g - p, inward)))
    return min(margins)
