"""Multi-generation Monte Carlo (MGMC, docs/paper.md "Multi-generation Monte Carlo").

Generation 1 samples every unit uniformly in [d_min, d_max]; generation j > 1 samples
uniformly in [d* - delta, d* + delta] around the best sample so far d*, clipped to the
range. Each generation is one batched relaxation, warm-started from the equilibrium of the
best sample so far (generation 1: the neutral's), scored by the heuristic (non-converged
samples score +inf and are counted). The best sample of all is kept. Draws come from
numpy's default generator seeded with `seed`, one [samples, units] block per generation,
so a run is reproducible from its seed (the batched relaxation is deterministic per sample).

Paper settings: six-rod CO 30 x 500, delta 1 cm, 24 edges; twelve-rod PD and DP 25 x 100,
delta 1 cm, 20 mirror pairs, from the 12 cm neutral.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import time
from pathlib import Path

import numpy as np

from ..errors import TenslabError
from ..fileio import write_atomic
from ..relax import SolverOptions
from .files import Policy
from .space import Scored, SearchSpace, search_space
from .stepping import Landing

STAT_COLUMNS = ("generation", "min_m", "mean_m", "std_m", "best_so_far_m", "non_converged", "seconds")


@dataclasses.dataclass
class MGMCResult:
    policy: Policy
    scored: Scored  # the best policy replayed from the start geometry
    landing: Landing
    stats: dict[str, np.ndarray]  # STAT_COLUMNS -> [generations]
    evaluations: int
    non_converged: int
    seconds: float
    seed: int
    space: SearchSpace
    top: np.ndarray | None = None  # [K, E] actuations: the best samples of the last generations (keep_top)

    @property
    def value(self) -> float:
        return float(self.scored.value[0])


def mgmc(robot, step: str, *, generations: int, samples: int, delta: float, seed: int, base=None, axis=None,
         neutral=None, start_geometry: str | None = None, mirror_pairs: bool | None = None,
         options: SolverOptions | None = None, numbering=None, name: str | None = None,
         progress=None, keep_top: int = 0, top_generations: int | None = None, start=None,
         rod_contact: bool = False) -> MGMCResult:
    """Run MGMC for a `step` policy. delta in m; progress(generation) is called after each one.
    keep_top: also keep `keep_top` samples with heuristic <= 0 of the last `top_generations`
    generations (default: the last half), the best and a spread of the rest (`spread`), for
    a verification on the plant.
    start: an actuation [E] to search around from the first generation on (a policy to
    improve, e.g. one that misses on the plant), as if it were the best sample so far.
    rod_contact: score shapes with rod-rod contact (space.py; off: the paper's model)."""
    if generations < 1 or samples < 1:
        raise TenslabError(f"MGMC needs at least one generation and one sample (got {generations} x {samples})")
    if not delta > 0:
        raise TenslabError(f"delta must be a positive length, got {delta!r} m")
    t0 = time.perf_counter()
    space = search_space(robot, step, base=base, axis=axis, neutral=neutral, start_geometry=start_geometry,
                         mirror_pairs=mirror_pairs, options=options, numbering=numbering, rod_contact=rod_contact)
    rng = np.random.default_rng(seed)
    lo, hi = space.unit_min, space.unit_max
    x_best = space.score(space.neutral[None], count=False).batch.positions[0]
    best_value, best_units = np.inf, None
    if start is not None:
        start = np.asarray(start, dtype=float)
        first = np.array([unit[0] for unit in space.units])
        if start.shape != (robot.n_edges,) or not np.allclose(space.actuation(start[first][None])[0], start, atol=1e-12):
            raise TenslabError("MGMC start: the actuation does not fit the search's units (other neutral, or mirror "
                               "pairs set apart)")
        scored0 = space.score(start[None], count=False)
        best_value, best_units, x_best = float(scored0.value[0]), start[first].copy(), scored0.batch.positions[0]
    stats = {column: np.zeros(generations) for column in STAT_COLUMNS}
    top_from = generations - (max(1, generations // 2) if top_generations is None else max(1, top_generations))
    top_values, top_units = np.empty(0), np.empty((0, len(lo)))
    for j in range(generations):
        if best_units is None:
            units = rng.uniform(lo, hi, (samples, len(lo)))
        else:
            units = np.clip(rng.uniform(best_units - delta, best_units + delta, (samples, len(lo))), lo, hi)
        scored = space.score(space.actuation(units), x_best)
        value = scored.value
        i = int(np.argmin(value))
        if value[i] < best_value:
            best_value, best_units, x_best = float(value[i]), units[i].copy(), scored.batch.positions[i]
        if keep_top and j >= top_from:
            ok = np.isfinite(value) & (value <= 0.0)
            top_values, top_units = np.concatenate([top_values, value[ok]]), np.concatenate([top_units, units[ok]])
            order = np.argsort(top_values, kind="stable")
            top_values, top_units = top_values[order], top_units[order]
        _record(stats, j, value, best_value, time.perf_counter() - t0)
        if progress is not None:
            progress(j + 1)
    if best_units is None:
        raise TenslabError(f"MGMC: no relaxation converged in {space.relaxations} samples (raise max_iter or tol)")
    style = "mirror_pairs_m" if space.mirror_pairs else "lengths_m"
    policy, replay, landing = space.policy(
        space.actuation(best_units[None])[0], name or f"mgmc-{step.lower()}", style,
        f"MGMC {step} step of the {robot.name}: {generations} generations x {samples} samples, "
        f"delta {delta * 100:g} cm, seed {seed} (tenslab search mgmc)")
    return MGMCResult(policy, replay, landing, stats, space.relaxations, space.non_converged,
                      time.perf_counter() - t0, seed, space,
                      space.actuation(top_units[spread(len(top_units), keep_top)]) if keep_top else None)


def spread(n: int, count: int) -> np.ndarray:
    """Indices of `count` of n ranked items: the best half of them first, then the rest evenly
    over the remaining ranks (a search's best samples all tip hard; on the plant the ones that
    tip more gently may be the ones that stop where they should)."""
    if n <= count:
        return np.arange(n)
    top = count // 2
    rest = np.unique(np.round(np.linspace(top, n - 1, count - top)).astype(int))
    return np.concatenate([np.arange(top), rest])


def _record(stats, j, value, best_value, seconds):
    finite = value[np.isfinite(value)]
    stats["generation"][j] = j + 1
    stats["min_m"][j] = finite.min() if len(finite) else np.nan
    stats["mean_m"][j] = finite.mean() if len(finite) else np.nan
    stats["std_m"][j] = finite.std() if len(finite) else np.nan
    stats["best_so_far_m"][j] = best_value
    stats["non_converged"][j] = len(value) - len(finite)
    stats["seconds"][j] = seconds


def write_stats_csv(result: MGMCResult, path: str | Path) -> None:
    """Per-generation statistics of the heuristic (m) as CSV."""
    text = io.StringIO()
    out = csv.writer(text, lineterminator="\n")
    out.writerow(STAT_COLUMNS)
    for j in range(len(result.stats["generation"])):
        out.writerow([int(result.stats[c][j]) if c in ("generation", "non_converged") else
                      f"{result.stats[c][j]:.9g}" for c in STAT_COLUMNS])
    write_atomic(path, text.getvalue())


def plot_stats(result: MGMCResult, path: str | Path, title: str | None = None) -> None:
    """PNG like the paper's MGMC figures: min and mean (+- std) heuristic per generation, cm."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.stats
    gen, mean, std = s["generation"], s["mean_m"] * 100, s["std_m"] * 100
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    ax.fill_between(gen, mean - std, mean + std, color="tab:blue", alpha=0.2, label="mean ± std")
    ax.plot(gen, mean, color="tab:blue", marker=".", label="mean")
    ax.plot(gen, s["min_m"] * 100, color="tab:red", marker=".", label="min")
    ax.plot(gen, s["best_so_far_m"] * 100, color="black", ls="--", lw=1, label="best so far")
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.set_xlabel("generation")
    ax.set_ylabel("heuristic (cm)")
    ax.set_title(title or f"MGMC {result.policy.step}, {result.policy.robot.name}, seed {result.seed}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
