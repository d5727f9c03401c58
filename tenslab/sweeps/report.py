"""`tenslab sweep report DIR`: the best designs per criterion and a plot per swept parameter.

Rows of the same search with different seeds form one "search" (the task label without its
seed); per design it counts with its best seed (lowest heuristic), as a lab would keep the
best of its MGMC runs. Energy and actuated edges only compare policies that step at all
(heuristic <= 0, docs/paper.md "The heuristic"): the energy of a policy that does not move the
robot is no merit.
"""

from __future__ import annotations

import io
import re
from pathlib import Path

from ..errors import TenslabError
from ..fileio import write_atomic
from .run import DONE, read_record, read_rows

# column, what a person reads, unit factor from SI, unit, which rows compete, resolution (SI)
# Values closer than the resolution tie (the lowest design number is named): the replay's
# 1e-6 N tolerance leaves ~1e-7 m of noise in the heuristic, which must not pick a "best".
CRITERIA = (
    ("heuristic_m", "heuristic (GCoM to the rotation axis; < 0: the step starts)", 100.0, "cm", "all", 1e-5),
    ("actuation_energy_J", "actuation energy PE(policy) - PE(neutral)", 1.0, "J", "stepping", 1e-3),
    ("actuated_edges", "edges off the neutral", 1.0, "edges", "stepping", 1),
)


def search_name(task_label: str) -> str:
    return re.sub(r"-seed-?\d+", "", task_label)


def parameter_text(key: str) -> str:
    """What a swept key means, with its unit (params.KEYS)."""
    from .params import KEYS
    generic = re.sub(r"spring_overrides\.[^.]+\.", "spring_overrides.A-B.", key)
    return KEYS.get(key) or KEYS.get(generic, "").replace("A-B", key.split(".")[1] if "." in key else "A-B")


def best_per_design(rows):
    """One row per (search, design): the seed with the lowest heuristic."""
    done = rows[rows["status"] == DONE].copy()
    done["search"] = done["task"].map(search_name)
    order = done.sort_values(["search", "design", "heuristic_m", "key"])
    return order.drop_duplicates(["search", "design"], keep="first").reset_index(drop=True)


def summarize(out: Path) -> dict:
    record = read_record(out)
    rows = read_rows(out)
    if not len(rows):
        raise TenslabError(f"{out}: no results yet (run `tenslab sweep SPEC --out {out}` first)")
    params = record["parameters"]
    best = best_per_design(rows)
    tops = []
    for search, group in best.groupby("search", sort=True):
        for column, what, _factor, _unit, who, resolution in CRITERIA:
            pool = group if who == "all" else group[group["heuristic_m"] <= 0.0]
            if not len(pool):
                continue
            steps = (pool[column] / resolution).round()
            tied = pool[steps == steps.min()]
            row = tied.sort_values("design").iloc[0]
            tops.append({"search": search, "criterion": column, "what": what, "design": int(row["design"]),
                         "tied_designs": len(tied), "resolution": resolution,
                         "parameters": {p: float(row[p]) for p in params}, "value": float(row[column]),
                         "heuristic_m": float(row["heuristic_m"]),
                         "actuation_energy_J": float(row["actuation_energy_J"]),
                         "actuated_edges": int(row["actuated_edges"])})
    failed = rows[rows["status"] != DONE]
    return {"name": record.get("name", ""), "robot": record["robot"], "designs": len(record["designs"]),
            "tasks_per_design": len(record["tasks"]), "done": int((rows["status"] == DONE).sum()),
            "failed": [{"key": r["key"], "error": r["error"]} for _, r in failed.iterrows()],
            "missing": len(record["designs"]) * len(record["tasks"]) - len(rows), "best": tops,
            "parameters": params, "_best_rows": best}


def write_plots(out: Path, summary: dict) -> list[Path]:
    """One PNG per swept parameter: every criterion against it, one series per search."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    best = summary["_best_rows"]
    folder = Path(out) / "report"
    folder.mkdir(exist_ok=True)
    paths = []
    for param in summary["parameters"]:
        fig, axes = plt.subplots(len(CRITERIA), 1, figsize=(7, 2.6 * len(CRITERIA)), dpi=110, sharex=True)
        for ax, (column, what, factor, unit, who, _) in zip(axes, CRITERIA):
            for search, group in best.groupby("search", sort=True):
                group = group.sort_values(param)
                steps = group["heuristic_m"] <= 0.0
                line, = ax.plot(group[param], group[column] * factor, marker="o", ms=4, lw=1, label=search)
                if who == "stepping" and (~steps).any():  # hollow: the policy does not step
                    ax.plot(group[param][~steps], group[column][~steps] * factor, "o", ms=7, mfc="none",
                            color=line.get_color())
            if column == "heuristic_m":
                ax.axhline(0.0, color="grey", lw=0.8)
            ax.set_ylabel(f"{unit}")
            ax.set_title(f"{what} ({unit}); lower is better", fontsize=9)
        axes[0].legend(fontsize=7)
        axes[-1].set_xlabel(f"{param}: {parameter_text(param)}")
        fig.suptitle(f"sweep {summary['name']} ({summary['robot']}): criteria against {param}\n"
                     f"best seed per design; hollow: policy does not step (heuristic > 0)", fontsize=10)
        fig.tight_layout()
        path = folder / f"{param}.png"
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png")
        plt.close(fig)
        write_atomic(path, buffer.getvalue())
        paths.append(path)
    return paths


def report_lines(summary: dict, paths) -> list[str]:
    lines = [f"sweep {summary['name']} ({summary['robot']}): {summary['designs']} designs x "
             f"{summary['tasks_per_design']} tasks: {summary['done']} done, {len(summary['failed'])} failed, "
             f"{summary['missing']} not run yet"]
    search = None
    for top in summary["best"]:
        if top["search"] != search:
            search = top["search"]
            lines.append(f"{search}: best design per criterion")
        where = ", ".join(f"{k}={v:g}" for k, v in top["parameters"].items())
        factor, unit = next((c[2], c[3]) for c in CRITERIA if c[0] == top["criterion"])
        ties = f" (ties with {top['tied_designs'] - 1} more within {top['resolution'] * factor:g} {unit})" \
            if top["tied_designs"] > 1 else ""
        lines.append(f"  lowest {top['criterion']:<20} design {top['design']} ({where}): heuristic "
                     f"{top['heuristic_m'] * 100:+.2f} cm, actuation energy {top['actuation_energy_J']:.3f} J, "
                     f"{top['actuated_edges']} edges{ties}")
    for fail in summary["failed"][:5]:
        lines.append(f"failed {fail['key']}: {fail['error']}")
    if len(summary["failed"]) > 5:
        lines.append(f"... and {len(summary['failed']) - 5} more failed (rerun the sweep to retry them)")
    lines.extend(f"plot: {p}" for p in paths)
    return lines
