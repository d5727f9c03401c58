"""The in-robot fit's words: a parameter direction as text, and the plain-language list of what
a fit could not determine (and so did not guess)."""

from __future__ import annotations

import numpy as np

from .layout import BLOCKS, LABELS, THRESHOLDS, Layout


def describe_direction(robot, raw: np.ndarray, top: int = 4) -> str:
    """'+1.00 rest 1-5, -0.71 ln k 2-7, ...': the largest components of a parameter direction."""
    n_edge = robot.n_edges
    order = np.argsort(-np.abs(raw))[:top]
    terms = [f"{raw[i]:+.2f} {LABELS[BLOCKS[i // n_edge]]} {robot.edge_name(i % n_edge)}" for i in order]
    rest = int(np.sum(np.abs(raw) > 0.05)) - len(order)
    return ", ".join(terms) + (f" (+{rest} more)" if rest > 0 else "")



def not_identified(robot, prior, ident, full: Layout, scale_from: str) -> list[str]:
    """Plain-language list of what this fit could not determine (and so did not guess)."""
    names = robot.edge_names()
    out = []
    if full.gauge == "logk" and not prior.k_measured.all():
        out.append("overall stiffness scale: every k scaled by one factor leaves the relaxed shape unchanged; "
                   f"kept as in the prior ({prior.source})")
    if full.gauge == "tgain":
        out.append("overall stiffness scale vs the motor-current constants: spool tensions give k times the "
                   "constant; the constants are taken as right on average (geometric mean of the tension gains = 1)")
    separated = prior.l0_measured
    if not separated.all():
        which = "every edge" if not separated.any() else ", ".join(n for n, s in zip(names, separated) if not s)
        out.append(f"zero offset vs spring l0 ({which}): lengths fix only their sum, the effective rest length; "
                   "a bench fit of l0 separates them")
    for block in BLOCKS:
        bad = np.flatnonzero(full.free[block] & ~ident.identified[block])
        if len(bad):
            unit = {"rest": " m", "toffset": " N"}.get(block, "")
            out.append(f"{LABELS[block]} of {len(bad)} edge(s) (standard error above {THRESHOLDS[block]:g}{unit}): "
                       f"{', '.join(names[e] for e in bad)}: "
                       + (f"kept as in the prior ({prior.source})" if block in ("rest", "logk")
                          else "kept as the recorded conversion had it"))
    out.extend(f"null direction: {text}" for text in ident.null_directions)
    return out
