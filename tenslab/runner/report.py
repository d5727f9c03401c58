"""report.md: per step a Table-3 style table (predicted, measured, error %) and summary figures.

Built from the journal's records alone, so an interrupted run reports what it got, and a
resumed step reports its last attempt. Lengths are printed in cm, as the paper prints them.
"""

from __future__ import annotations

from pathlib import PurePath

import numpy as np

from .compare import error_percent, summary
from .records import LINK_TROUBLE, Kind, of_kind
from .store import per_edge

DEFORMATION = "deformation"
PAPER_TABLE3 = "table3-edge-lengths.csv"  # the paper's Table 3, shipped in tenslab/experiments/data


def is_papers_table3(reference: dict | None) -> bool:
    """Whether a reference file is the paper's own Table 3 (docs/paper.md "Validation on hardware (Table 3)")."""
    return bool(reference) and PurePath(reference.get("file") or "").name == PAPER_TABLE3


def reference_label(reference: dict | None) -> str:
    return "paper's Table 3" if is_papers_table3(reference) else "reference"


def reference_errors(reference: dict, edges: list[str]) -> np.ndarray:
    """The reference's own error % per edge: |its measured - its simulated| / its simulated x 100
    (the paper's Table 3 error), NaN where a row lacks either column."""
    rows = [reference["edges"].get(name, {}) for name in edges]
    simulated = np.array([r.get("simulated_cm", np.nan) for r in rows], dtype=float)
    measured = np.array([r.get("measured_cm", np.nan) for r in rows], dtype=float)
    return error_percent(measured, simulated)


def simulated_robot(manifest: dict) -> bool:
    """Whether the run's "measured" lengths come from tenslab's simulated robot, not hardware:
    its port is sim://, or the firmware that answered is tenslab's simulated one."""
    port = (manifest.get("experiment") or {}).get("port") or ""
    firmware = str((manifest.get("firmware") or {}).get("firmware") or "")
    return port.startswith("sim://") or firmware.startswith("tenslab-sim")


def stage_results(records: list[dict]) -> dict:
    """(unit, stage, part) -> {"prediction": record, "comparison": record or None}, last attempt wins."""
    out: dict = {}
    for r in records:
        key = (r.get("unit"), r.get("stage"), r.get("part", 0))
        if r["kind"] == Kind.PREDICTION:
            out[key] = {"prediction": r, "comparison": None, "settled": None}
        elif r["kind"] == Kind.COMPARISON and key in out:
            out[key]["comparison"] = r
        elif r["kind"] == Kind.SETTLED and key in out:
            out[key]["settled"] = r
    return out


def build_report(manifest: dict, records: list[dict]) -> str:
    edges = manifest["edges"]
    lines = _header(manifest, records)
    units = {r["unit"]: r for r in of_kind(records, Kind.UNIT_START)}  # last attempt's
    done = {r["unit"] for r in of_kind(records, Kind.UNIT_DONE)}
    results = stage_results(records)
    events = list(of_kind(records, Kind.EVENT))
    all_errors = []
    completed = manifest.get("status") == "completed"
    for key, start in units.items():
        # a completed run's plan ran to its end: every step it began is finished
        state = "" if key in done or completed else " (not finished)"
        lines += ["", f"## Step {key}: {start['name']}{state}", ""]
        for (unit, stage, part), res in results.items():
            if unit != key or stage != DEFORMATION:
                continue
            lines += deformation_table(res, part, edges, start, manifest["experiment"].get("reference"),
                                       simulated=simulated_robot(manifest))
            comparison = res["comparison"]
            if comparison:
                all_errors.append(per_edge(comparison["error_percent"], len(edges)))
            tipping = [f"- {e['stage']}: {e['text']}" for e in events if e["unit"] == key and e["part"] == part]
            lines += [""] + tipping if tipping else []
            lines += landings(res["prediction"])
            lines.append("")
        for r in of_kind(records, Kind.WRONG_BASE):
            if r["unit"] == key:
                done = {"stop": "the run stopped", "skip": "not commanded"}.get(r["action"], "went on as planned")
                lines += ["", f"**Not on the policy's base**: {r['text']} ({done})."]
        others = [(stage, res) for (unit, stage, _), res in results.items() if unit == key and stage != DEFORMATION]
        if any(res["comparison"] or res["settled"] for _, res in others):
            lines += ["", "| stage | " + " | ".join(_SUMMARY_HEAD) + " |", "|---|" + "---:|" * len(_SUMMARY_HEAD)]
            lines += [f"| {stage} | " + " | ".join(_summary_cells(res)) + " |" for stage, res in others]
            spreads = [(stage, res["comparison"]) for stage, res in others
                       if res["comparison"] and res["comparison"].get("median_reading_spread_m") is not None]
            if spreads:
                lines += ["", "Spread of the readings averaged (median over the edges, mm): "
                          + ", ".join(f"{stage} {c['median_reading_spread_m'] * 1000:.2f} ({c['readings']} readings)"
                                      for stage, c in spreads) + "."]
    lines += landing_table(records)
    lines += _stances(records)
    if all_errors:
        total = summary(np.concatenate(all_errors))
        lines += ["", "## Summary", "",
                  "Error % over every deformation measured: " + _figures(total)]
    return "\n".join(lines) + "\n"


def landing_table(records: list[dict]) -> list[str]:
    """Per deformation, the predicted landing against the stance reached (the `landing` records,
    runner/landing.py); the last attempt of a step wins."""
    rows = {(r["unit"], r.get("part", 0)): r for r in of_kind(records, Kind.LANDING)}
    if not rows:
        return []
    poly = lambda nodes: "-" if nodes is None else "(" + ",".join(str(n) for n in nodes) + ")"  # noqa: E731
    agree = {True: "yes", False: "**NO**", None: "-"}
    out = ["", "## Landings", "",
           "| step | policy | predicted landing | reached | agrees |", "|---|---|---|---|---|"]
    for (unit, _), r in rows.items():
        predicted = poly(r["predicted"]) + (f" ({r['predicted_by']})" if r["predicted_by"] else "")
        out.append(f"| {unit} | {r['policy']} | {predicted} | {poly(r['reached'])} ({r['reached_by']}) | "
                   f"{agree[r['agrees']]} |")
    wrong = sum(r["agrees"] is False for r in rows.values())
    out += ["", f"{wrong} of {len(rows)} landings differ from the prediction." if wrong
            else "Every landing checked is where it was predicted."]
    out += ["", "Predicted: the plant's roll (dynamic scene), the quasi-static tipping (ground, standing) or the "
            "policy file's landing (form-finding); reached: the robot's ground contacts, else its IMU."]
    return out


def _stances(records: list[dict]) -> list[str]:
    """The robot's stances in turn and the distance travelled (the executor's `stance` records):
    an estimate from rolling kinematics, marked as one; motion capture wins where the run has it."""
    seen = [r for r in records if r["kind"] == Kind.STANCE]
    if not seen:
        return []
    text = " -> ".join("(" + ",".join(str(n) for n in r["nodes"]) + ")" for r in seen)
    out = ["", "## On the floor", "",
           f"Stances in turn (nodes on the floor, from the robot's ground contacts): {text}; {len(seen) - 1} rolls.", "",
           f"Distance travelled: **{seen[-1]['travelled_m'] * 100:.1f} cm, an estimate** from rolling kinematics "
           "(horizontal travel of the centre of mass: each roll turns the stage's predicted shape about the nodes "
           "the two stances share; a change of shape on a stance keeps the centre of mass above the same point of "
           "the floor while the feet slide; runner/track.py). Against the MuJoCo plant's true travel it read "
           "+3 to +9 % on forward-roll (docs/rolling.md); a single step can be off by more."]
    mocap = captured_travel(records)
    if mocap is not None:
        out += ["", f"Measured by motion capture: **{mocap * 100:.1f} cm** (centre of the captured nodes, "
                    "first to last capture): this, not the estimate, is the distance travelled."]
    return out


def captured_travel(records: list[dict]) -> float | None:
    """Travel of the captured nodes' centre from the first capture to the last, m
    (samples with positions_m, motion capture); None without captures."""
    frames = [np.asarray(r["positions_m"], dtype=float) for r in records
              if r["kind"] == Kind.SAMPLE and r.get("positions_m") is not None]
    if len(frames) < 2:
        return None
    a, b = (np.nanmean(f, axis=0) for f in (frames[0], frames[-1]))  # a capture's frame is any: its whole distance
    return float(np.linalg.norm(b - a))


def landings(p: dict) -> list[str]:
    """The dynamic scene's landing (the step on the plant) beside the quasi-static one."""
    roll, quasi = p.get("dynamic"), p.get("landing")
    if not roll or not quasi:
        return []
    polygons = lambda seq: " -> ".join("(" + ",".join(str(n) for n in b) + ")" for b in seq)  # noqa: E731
    rest = quasi["polygons"][-1] if quasi["at_rest"] else None
    rows = [("quasi-static (rigid tipping)", polygons(quasi["polygons"]), rest, len(quasi["axes"]), "-", "-"),
            (f"dynamic (plant: friction {roll['friction']:g}, ramp {roll['ramp_s']:g} s, settle {roll['settle_s']:g} s"
             + (f", recovery {roll['recover_s']:g} s" if roll.get("recover_s") else "") + ")",
             polygons(roll["bases"]), roll["rest_base"] if roll["at_rest"] else None, roll["rolls"],
             f"{roll['distance_m'] * 100:.1f}", f"{roll['max_tension_N']:.1f}")]
    out = ["", "| landing | bases in turn | rests on | rolls | distance cm | largest tension N |",
           "|---|---|---|---:|---:|---:|"]
    for model, seq, rest_base, rolls, distance, tension in rows:
        rest_text = polygons([rest_base]) if rest_base is not None else "not at rest"
        out.append(f"| {model} | {seq} | {rest_text} | {rolls} | {distance} | {tension} |")
    return out


_SUMMARY_HEAD = ("edges", "max error %", "mean error %", "rms error %", "settled")


def _summary_cells(res) -> list[str]:
    c = res["comparison"]
    settled = _settled(res)
    if not c:
        return ["-", "-", "-", "-", settled]
    return [str(c["n_edges"]), _pct(c["max_percent"]), _pct(c["mean_percent"]), _pct(c["rms_percent"]), settled]


def _settled(res) -> str:
    s = res["settled"]
    if s is None:
        return "-"
    return f"yes ({s['seconds']:.1f} s)" if s["settled"] else f"NO ({s.get('text', 'timed out')})"


def deformation_table(res, part, edges, start, reference=None, simulated=False) -> list[str]:
    p, c = res["prediction"], res["comparison"]
    n = len(edges)
    d, predicted = per_edge(p["d_m"], n), per_edge(p["lengths_m"], n)
    title = f"Policy {p['policy']}" + (f" (part {part} of {len(start['parts'])})" if len(start["parts"]) > 1 else "")
    out = [f"### {title}", ""]
    if not p["converged"]:
        out += [f"**The prediction did not converge**: {p['message']}", ""]
    if p.get("heuristic_m") is not None:
        out += [f"Heuristic on the base: {p['heuristic_m'] * 100:+.2f} cm "
                f"(GCoM {'outside' if p['heuristic_m'] < 0 else 'inside'} the base polygon).", ""]
    head, cells = ["edge", "d cm", "predicted cm"], [[edges[e], f"{d[e] * 100:.1f}", f"{predicted[e] * 100:.2f}"]
                                                     for e in range(n)]
    if c is not None:
        measured, errors = per_edge(c["measured_m"], n), per_edge(c["error_percent"], n)
        head += [f"measured cm ({c['source']}{', simulated robot' if simulated else ''})", "error %"]
        for e in range(n):
            cells[e] += [_cm(measured[e]), _pct(errors[e])]
        if c.get("readings"):  # measure.readings: the mean of N readings, with their spread
            spread = per_edge(c["reading_spread_m"], n)
            head += [f"spread mm ({c['readings']} readings)"]
            for e in range(n):
                cells[e] += ["-" if not np.isfinite(spread[e]) else f"{spread[e] * 1000:.2f}"]
    label = reference_label(reference)
    if reference:  # shown beside, for comparison: e.g. the paper's simulated and measured lengths
        head += [f"{label} simulated cm", f"{label} measured cm"]
        for e in range(n):
            row = reference["edges"].get(edges[e], {})
            cells[e] += [_number(row.get("simulated_cm")), _number(row.get("measured_cm"))]
    out += ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    out += ["| " + " | ".join(row) + " |" for row in cells]
    own = summary(reference_errors(reference, edges)) if reference else None
    if reference:
        out += ["", ("The paper's Table 3 columns (its simulated and its hardware's measured lengths, cm): "
                     if is_papers_table3(reference) else "Reference columns: ") + f"{reference['file']}."]
    if c is not None and simulated:
        out += ["", "Measured here by tenslab's simulated robot (its firmware and hidden springs), not hardware."]
    if c is None:
        out += ["", "No measurement (dry run, or none in the measurement file)."]
        if own and own["n_edges"]:
            out += ["", _own_error(reference, own)]
        return out
    out += ["", "Error % = |measured - predicted| / predicted x 100 (as the paper's Table 3): tenslab's " + _figures(c)]
    if own and own["n_edges"]:
        out += [_own_error(reference, own)]
    out += averaged_line(c)
    if res["settled"] is not None:
        s = res["settled"]
        out += ["", f"Settled in {s['seconds']:.2f} s." if s["settled"]
                else f"**Not settled** when measured: {s.get('text', '')}."]
    return out


def _own_error(reference, own) -> str:
    if is_papers_table3(reference):
        return ("The paper's own error (Table 3: its hardware's measured against its simulated lengths, the same "
                "formula): " + _figures(own))
    return "The reference's own error (its measured against its simulated lengths): " + _figures(own)


def averaged_line(c: dict) -> list[str]:
    """How a stage measured as the mean of measure.readings readings was averaged (none for one)."""
    if not c or not c.get("readings"):
        return []
    median = c.get("median_reading_spread_m")
    if median is None:
        return []
    n = c["readings"]
    return ["", f"Measured lengths are the mean of {n} readings per edge: their spread (sample standard deviation) "
                f"is {median * 1000:.2f} mm (median over the edges), so each mean is good to about "
                f"{median * 1000 / np.sqrt(n):.2f} mm (spread / sqrt({n}))."]


def _number(value) -> str:
    return "-" if value is None else f"{value:.1f}"  # the paper's precision


def _figures(s) -> str:
    return (f"max {_pct(s['max_percent'])}, mean {_pct(s['mean_percent'])}, rms {_pct(s['rms_percent'])} "
            f"over {s['n_edges']} edge lengths.")


def _pct(value) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.2f}"


def _cm(value) -> str:
    return "-" if not np.isfinite(value) else f"{value * 100:.2f}"


def _header(m: dict, records: list[dict]) -> list[str]:
    exp = m["experiment"]
    lines = [f"# Run {m.get('id', '(dry run)')}: {exp['name']}", ""]
    status = m.get("status", "?")
    where = m.get("position") or {}
    lines.append(f"- status: **{status}**" + (f": {m['reason']}" if m.get("reason") else ""))
    if status != "completed" and where:
        lines.append(f"- stopped at: step {where.get('unit')} ({where.get('name')}), stage {where.get('stage')}"
                     + (f", part {where['part']}" if where.get("part") else ""))
    lines += [f"- experiment: {exp['file']} (sha256 {exp['sha256'][:12]})",
              f"- robot: {exp['robot']}, port {exp['port'] or 'none'}, scene {exp['scene']}, "
              f"measured by {exp['measure']['source']}" + (f" ({exp['measure']['file']})" if exp['measure']['file'] else "")]
    if m.get("firmware"):
        fw = m["firmware"]
        lines.append("- firmware: " + ", ".join(f"{k}={v}" for k, v in fw.items()))
    lines += [f"- **note**: {note}" for note in m.get("notes") or []]  # how the run differs from its file
    if exp.get("calibration"):
        lines.append(f"- calibration: {exp['calibration']['file']} (sha256 {exp['calibration']['sha256'][:12]})")
    solver = m.get("solver") or {}
    if solver:
        lines.append(f"- solver: accuracy {solver.get('accuracy') or 'balanced'}, tol {solver.get('tol'):g} N, "
                     f"max_iter {solver.get('max_iter')}")
    if m.get("started"):
        lines.append(f"- started {m['started']}, stopped {m.get('stopped') or '-'}, "
                     f"{len(m.get('attempts') or [])} attempt(s)")
    n_samples = sum(r["kind"] == Kind.SAMPLE for r in records)
    faults = list(of_kind(records, Kind.FAULT))
    recovered = sum(r["kind"] == Kind.LINK for r in records)
    if status == "dry run":
        lines.append("- dry run: the solver's predictions" + (" and the file's measurements" if n_samples else "")
                     + "; no robot was connected")
    else:
        lines.append(f"- {n_samples} samples, {len(faults)} faults, {recovered} link troubles recovered by the link")
    link = {k: v for k, v in (m.get("link") or {}).items() if k in LINK_TROUBLE and v}
    if link:
        lines.append("- link (last attempt): " + ", ".join(f"{k} {v}" for k, v in link.items()))
    for f in faults[-10:]:
        lines.append(f"  - fault at step {f['unit']} stage {f['stage']} ({f['action']}): {f['error']}: "
                     f"{f['message']} -> {f['outcome']}")
    attempt = 1
    for r in records:  # a stop of an earlier attempt is history: a later attempt resumed from it
        if r["kind"] == Kind.RUN_START:
            attempt = r.get("attempt", attempt)
        elif r["kind"] == Kind.STOPPED:
            if attempt < len(m.get("attempts") or [attempt]):
                lines.append(f"- attempt {attempt} stopped: {r['reason']}; a later attempt resumed the run")
            else:
                lines.append(f"- stopped: {r['reason']}; robot: {r['safe_state']}")
    return lines
