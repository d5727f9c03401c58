"""Calibration files (TOML, format: docs/calibration.md): building, atomic writing, loading,
and applying a calibration to the robot model so that the solver predicts with it.

Two kinds share one layout: ``kind = "bench"`` holds spring fits (``[springs.ID]``), and
``kind = "in-robot"`` holds every edge's effective spring and actuator zero offset
(``[edges."A-B"]``). Unknown quantities are left out, never written as a guess.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import math
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import TenslabError
from ..fileio import parse_toml, read_text, write_atomic

FORMAT = "tenslab-calibration"
FORMAT_VERSION = 1
KINDS = ("bench", "in-robot")
ANY_SPRING = "*"
SIGNED_KEYS = ("zero_offset_m", "gain")  # may be negative

# Physical bounds of every number a calibration file holds (inclusive; SI units): generous for
# any cable-driven tensegrity a lab builds (the paper's springs: k 770-1193 N/m, l0 3.8 cm;
# its actuators 8-30 cm), tight enough that a typo or an overflow (l0 = 1e300) is refused by
# name instead of becoming a "converged" fit with a slack robot. (low, high, unit, what).
_K, _L0, _LEN = (1.0, 1e5, "N/m", "a spring stiffness"), (1e-4, 0.5, "m", "a spring rest length"), \
    (1e-3, 1.0, "m", "an edge or actuator length")
BOUNDS = {
    "k_N_per_m": _K, "k_eff_N_per_m": _K, "spring_k_N_per_m": _K,
    "k_se_N_per_m": (0.0, 1e5, "N/m", "a standard error of k"),
    "k_se_jacobian_N_per_m": (0.0, 1e5, "N/m", "a standard error of k"),
    "k_eff_se_N_per_m": (0.0, 1e5, "N/m", "a standard error of k"),
    "l0_m": _L0, "spring_l0_m": _L0,
    "l0_se_m": (0.0, 0.5, "m", "a standard error of l0"), "spring_l0_se_m": (0.0, 0.5, "m", "a standard error of l0"),
    "l0_se_jacobian_m": (0.0, 0.5, "m", "a standard error of l0"),
    "rest_m": (1e-4, 1.0, "m", "an edge's rest length (springs' l0 + zero offset)"),
    "rest_se_m": (0.0, 1.0, "m", "a standard error of a rest length"),
    "d_ref_m": _LEN,
    "zero_offset_m": (-0.05, 0.05, "m", "an actuator zero offset"),
    "zero_offset_se_m": (0.0, 0.05, "m", "a standard error of a zero offset"),
    "gain": (-0.5, 0.5, "", "an actuator gain (true/commanded slope - 1)"),
    "gain_se": (0.0, 0.5, "", "a standard error of a gain"),
    "tension_reading_gain": (0.1, 10.0, "", "a tension reading's gain"),
    "tension_reading_gain_se": (0.0, 10.0, "", "a standard error of a tension gain"),
    "tension_reading_offset_N": (-50.0, 50.0, "N", "a tension reading's offset"),
    "tension_reading_offset_se_N": (0.0, 50.0, "N", "a standard error of a tension offset"),
}
DRIVER_BOUNDS = {  # [edges.X.driver]: the fields of LinearCalibration / SpoolCalibration
    "metres_per_unit": (1e-9, 1e-2, "m", "metres per actuator unit"),
    "offset_m": (-1.0, 1.0, "m", "an actuator's offset"),
    "radius_m": (1e-3, 0.1, "m", "a spool radius"),
    "zero_m": (-1.0, 1.0, "m", "a spool's zero length"),
    "counts_per_rev": (1, 1e7, "", "encoder counts per spool turn"),
    "newton_per_mA": (1e-5, 10.0, "N/mA", "a motor's current constant"),
    "current_offset_mA": (-1e4, 1e4, "mA", "a current reading's offset"),
}


class CalibrationFileError(TenslabError):
    """A calibration file is missing, malformed, or does not fit the robot."""


def file_sha256(path) -> str:
    """The hash a run manifest records for a calibration (or data) file."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# -- building ------------------------------------------------------------------------------

def _header(kind: str, robot_name: str, meta: dict) -> dict:
    head = {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": kind, "robot": robot_name,
            "robot_id": str(meta.get("robot_id", "")),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "tenslab_version": __version__,
            "firmware_serial": str(meta.get("firmware_serial", "")),
            "firmware_version": str(meta.get("firmware_version", "")),
            "data_file": str(meta.get("data_file", "")), "data_sha256": str(meta.get("data_sha256", ""))}
    return head


def _finite(mapping: dict) -> dict:
    """Drop unknown (NaN / inf / None) values: a file leaves out what it does not know."""
    def ok(v):
        if v is None:
            return False
        if isinstance(v, float):
            return math.isfinite(v)
        if isinstance(v, list):
            return all(ok(x) for x in v)
        return True
    return {k: v for k, v in mapping.items() if ok(v)}


def bench_document(fits, meta: dict | None = None, robot_name: str = "") -> dict:
    """A bench calibration: one [springs.ID] table per SpringFit."""
    meta = dict(meta or {})
    doc = {"calibration": _header("bench", robot_name, meta), "springs": {}}
    for fit in fits:
        doc["springs"][fit.spring] = _finite(fit.summary())
        doc["springs"][fit.spring].pop("spring")
    return doc


def in_robot_document(fit, meta: dict | None = None) -> dict:
    """An in-robot calibration from an `InRobotFit` (tenslab.calibration.fit)."""
    import json
    meta = dict(meta or {})
    robot, prior, ident, p = fit.robot, fit.prior, fit.ident, fit.params
    head = _header("in-robot", robot.name, meta)
    head["numbering"] = robot.numbering
    head["prior"] = prior.source
    ratio = fit.k_eff / prior.k_eff  # the fit changes the edge's springs by one common factor
    offsets = fit.rest - prior.l0_sum
    separated = prior.l0_measured
    rms = {f"rms_{which}_{model}_m": value for which, row in fit.rms.items() for model, value in row.items()}
    doc = {"calibration": head,
           "fit": _finite({
               "method": "robust (soft-L1) least squares on predicted minus measured mean edge lengths"
                         + (" and spool tension readings" if fit.tension_data else "")
                         + ", through the relaxation solver; standard errors from the exact Jacobian, "
                           "scaled by sqrt(chi2/dof) when above 1",
               "scene": fit.stance.name,  # free-floating, or standing on the floor (each pose on its base)
               "rod_contact": fit.stance.scene(robot).rod_contact,  # the forward model kept the rods apart
               **({"poses_left_out": fit.left_out} if fit.left_out else {}),
               "n_poses_fit": fit.n_poses["fit"], "n_poses_holdout": fit.n_poses["holdout"],
               "n_readings_per_pose": fit.n_readings, "length_sigma_m": fit.data_fit.length_sigma,
               "length_sigma_source": fit.data_fit.sigma_source, "chi2_per_dof": ident.chi2_per_dof,
               "stiffness_scale_from": fit.scale_from, **rms, "function_evaluations": fit.nfev,
               "seconds": fit.seconds, "not_identified": fit.not_identified, "weakest_directions": ident.weakest}),
           "actuators": {"kind": robot.edge_kind,
                         "true_length": "commanded + zero_offset_m + gain * (commanded - d_ref_m)",
                         "tension_reading": "tension_reading_gain * true tension + tension_reading_offset_N"},
           "edges": {}}
    conversions = json.loads(meta["conversions"]) if meta.get("conversions") else None
    k_kind = "absolute" if fit.scale_from != prior.source or prior.k_measured.all() else "relative"

    def known(block, e, value):
        return float(value) if ident.identified[block][e] else None

    for e, name in enumerate(robot.edge_names()):
        l0_se = prior.spring_l0_se[e]
        entry = _finite({
            "k_eff_N_per_m": float(fit.k_eff[e]), "k_eff_se_N_per_m": float(fit.k_eff_se[e]),
            "k_identified": k_kind if ident.identified["logk"][e] else "no",
            "rest_m": float(fit.rest[e]), "rest_se_m": known("rest", e, ident.se["rest"][e]),
            "rest_identified": bool(ident.identified["rest"][e]),
            "spring_k_N_per_m": [float(k) for k in prior.spring_k[e] * ratio[e]],
            "spring_l0_m": [float(v) for v in prior.spring_l0[e]],
            "spring_l0_se_m": [float(v) for v in l0_se] if separated[e] else None,
            "d_ref_m": float(fit.d_ref[e]),
            "zero_offset_m": float(offsets[e]),
            "zero_offset_se_m": float(np.hypot(ident.se["rest"][e], np.sqrt(np.sum(l0_se ** 2))))
            if separated[e] and ident.identified["rest"][e] else None,
            "zero_offset_separated": bool(separated[e]),
            "gain": float(p["gain"][e]), "gain_se": known("gain", e, ident.se["gain"][e]),
            "gain_identified": bool(ident.identified["gain"][e]),
        })
        if fit.data_fit.tension_edges[e]:
            entry.update(_finite({
                "tension_reading_gain": float(np.exp(p["tgain"][e])),
                "tension_reading_gain_se": known("tgain", e, np.exp(p["tgain"][e]) * ident.se["tgain"][e]),
                "tension_reading_offset_N": float(p["toffset"][e]),
                "tension_reading_offset_se_N": known("toffset", e, ident.se["toffset"][e])}))
        if conversions is not None:
            entry["driver"] = corrected_conversion(entry, conversions[e])
        doc["edges"][name] = entry
    return doc


def corrected_conversion(entry: dict, used: dict) -> dict:
    """The driver conversion that makes commanded lengths true ones and tension readings true
    tensions, from the conversion `used` while recording and an edge's fitted corrections.

    Linear actuator {metres_per_unit, offset_m}: d = offset_m + metres_per_unit * units.
    Spool {radius_m, zero_m, counts_per_rev, newton_per_mA, current_offset_mA}:
    d = zero_m + 2 pi radius_m counts / counts_per_rev, T = newton_per_mA (I - current_offset_mA).
    With true = (1 + g) d + o - g d_ref (o: zero_offset_m, g: gain): scale and zero map alike;
    with reading = a T + b: newton_per_mA / a, current_offset_mA + b / newton_per_mA.
    """
    g, o, d_ref = entry.get("gain", 0.0), entry["zero_offset_m"], entry["d_ref_m"]
    out = dict(used)
    if "metres_per_unit" in used:
        out["metres_per_unit"] = used["metres_per_unit"] * (1 + g)
        out["offset_m"] = (1 + g) * used["offset_m"] + o - g * d_ref
    else:
        out["radius_m"] = used["radius_m"] * (1 + g)
        out["zero_m"] = (1 + g) * used["zero_m"] + o - g * d_ref
        if "tension_reading_gain" in entry:
            out["newton_per_mA"] = used["newton_per_mA"] / entry["tension_reading_gain"]
            out["current_offset_mA"] = used["current_offset_mA"] + entry["tension_reading_offset_N"] / used["newton_per_mA"]
    return out


def save_calibration(doc: dict, path) -> str:
    """Write a calibration document atomically; returns the file's sha256."""
    import tomli_w
    text = tomli_w.dumps(doc)
    write_atomic(path, text)
    return hashlib.sha256(text.encode()).hexdigest()


# -- loading -------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Calibration:
    doc: dict
    path: str
    sha256: str

    @property
    def kind(self) -> str:
        return self.doc["calibration"]["kind"]

    @property
    def robot(self) -> str:
        return self.doc["calibration"].get("robot", "")

    @property
    def header(self) -> dict:
        return self.doc["calibration"]


def load_calibration(path) -> Calibration:
    """Read and check a calibration file; CalibrationFileError names the file and key."""
    path = Path(path)
    text = read_text(path, CalibrationFileError, missing="no such calibration file")
    doc = parse_toml(text, path, CalibrationFileError)
    raw = text.encode()  # the file's own bytes: it decoded as UTF-8, which round-trips exactly
    head = doc.get("calibration")
    if not isinstance(head, dict) or head.get("format") != FORMAT:
        raise CalibrationFileError(f"{path}: key 'calibration.format': not a tenslab calibration file "
                                   f"(expected format = \"{FORMAT}\")")
    if head.get("format_version") != FORMAT_VERSION:
        raise CalibrationFileError(f"{path}: key 'calibration.format_version': {head.get('format_version')!r} "
                                   f"is not supported (this tenslab reads {FORMAT_VERSION})")
    if head.get("kind") not in KINDS:
        raise CalibrationFileError(f"{path}: key 'calibration.kind': {head.get('kind')!r} is not one of "
                                   f"{', '.join(KINDS)}")
    section = "springs" if head["kind"] == "bench" else "edges"
    need = ("k_N_per_m", "l0_m") if section == "springs" else ("k_eff_N_per_m", "rest_m", "spring_k_N_per_m",
                                                                "spring_l0_m", "zero_offset_m", "d_ref_m")
    table = doc.get(section)
    if not isinstance(table, dict) or not table:
        raise CalibrationFileError(f"{path}: missing table [{section}]")
    for name, entry in table.items():
        for key in (*need, "gain"):
            if key not in entry:
                if key == "gain":  # optional: no gain fitted
                    continue
                raise CalibrationFileError(f"{path}: key '{section}.{name}.{key}' is missing")
            values = entry[key] if isinstance(entry[key], list) else [entry[key]]
            signed = key in SIGNED_KEYS
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                       and (v > 0 or signed) for v in values):
                raise CalibrationFileError(f"{path}: key '{section}.{name}.{key}': {entry[key]!r} is not a "
                                           f"{'finite' if signed else 'positive'} number"
                                           + (" list" if isinstance(entry[key], list) else ""))
        _check_bounds(path, f"{section}.{name}", entry, BOUNDS)
        if isinstance(entry.get("driver"), dict):
            _check_bounds(path, f"{section}.{name}.driver", entry["driver"], DRIVER_BOUNDS)
    return Calibration(doc=doc, path=str(path), sha256=hashlib.sha256(raw).hexdigest())


def _check_bounds(path, where: str, entry: dict, bounds: dict) -> None:
    """Every value of `entry` that `bounds` knows must be a number within its physical range."""
    for key, (low, high, unit, what) in bounds.items():
        if key not in entry:
            continue
        values = entry[key] if isinstance(entry[key], list) else [entry[key]]
        for v in values:
            number = isinstance(v, (int, float)) and not isinstance(v, bool)
            if not (number and math.isfinite(v) and low <= v <= high):
                raise CalibrationFileError(
                    f"{path}: key '{where}.{key}': {v!r} is outside the physical range {low:g} .. {high:g}"
                    f"{' ' + unit if unit else ''} ({what})")


def manifest_entry(cal: Calibration) -> dict:
    """What a run manifest records about the calibration it predicted with."""
    head = cal.header
    return {"path": cal.path, "sha256": cal.sha256, "kind": cal.kind, "robot": head.get("robot", ""),
            "robot_id": head.get("robot_id", ""), "date": head.get("date", ""),
            "firmware_serial": head.get("firmware_serial", ""), "data_sha256": head.get("data_sha256", "")}


# -- applying ------------------------------------------------------------------------------

def spring_targets(robot, spring_id: str, where: str) -> list[tuple[int, int]]:
    """(edge, spring) slots a bench spring id stands for: '*', 'A-B' or 'A-B/S' (S from 1)."""
    if spring_id == ANY_SPRING:
        return [(e, s) for e in range(robot.n_edges) for s in range(robot.springs_per_edge)]
    edge_text, _, number = spring_id.partition("/")
    try:
        e = robot.parse_edge(edge_text)
    except TenslabError as exc:
        raise CalibrationFileError(f"{where}: spring id {spring_id!r}: {exc} (ids are '*', 'A-B' or 'A-B/S')") from None
    if not number:
        if robot.springs_per_edge != 1:
            raise CalibrationFileError(f"{where}: spring id {spring_id!r}: edge {edge_text} has "
                                       f"{robot.springs_per_edge} springs; name one as {edge_text}/1 .. "
                                       f"{edge_text}/{robot.springs_per_edge}")
        return [(e, 0)]
    if not number.isdigit() or not 1 <= int(number) <= robot.springs_per_edge:
        raise CalibrationFileError(f"{where}: spring id {spring_id!r}: spring number must be 1.."
                                   f"{robot.springs_per_edge}")
    return [(e, int(number) - 1)]


def bench_prior(robot, cal: Calibration):
    """The in-robot fit's prior from a bench calibration: its springs where given, nominal elsewhere."""
    from .fit import Prior
    if cal.kind != "bench":
        raise CalibrationFileError(f"{cal.path}: a prior must be a bench calibration, this one is {cal.kind!r}")
    shape = robot.spring_k.shape
    k, l0 = robot.spring_k.copy(), robot.spring_l0.copy()
    k_se, l0_se = np.full(shape, np.nan), np.full(shape, np.nan)
    springs = cal.doc["springs"]
    # a specific spring id wins over '*'
    for spring_id in sorted(springs, key=lambda s: s != ANY_SPRING):
        entry = springs[spring_id]
        for e, s in spring_targets(robot, spring_id, cal.path):
            k[e, s], l0[e, s] = entry["k_N_per_m"], entry["l0_m"]
            k_se[e, s] = entry.get("k_se_N_per_m", np.nan)
            l0_se[e, s] = 0.0 if entry.get("l0_fixed") else entry.get("l0_se_m", np.nan)
    covered, total = int(np.isfinite(k_se).sum()), k_se.size
    source = f"bench ({Path(cal.path).name})" + ("" if covered == total else
                                                 f" for {covered} of {total} springs, nominal elsewhere")
    return Prior(k, l0, k_se, l0_se, source=source)


def apply_calibration(robot, cal: Calibration, offsets: bool = False):
    """The robot model with the calibration's springs, so that `relax` predicts with it.

    By default the springs are the physical ones, for *true* actuator lengths: what a driver
    that loaded the calibration's conversions commands (`driver_conversions`). For a driver
    that did not, predict with ``relax(apply_calibration(robot, cal), true_actuation(cal, robot, d))``,
    or pass offsets=True to fold each edge's zero offset into its springs' l0 (split evenly:
    the solver only sees their sum), exact only when no actuator gain was fitted.
    """
    if cal.robot and cal.robot != robot.name:
        raise CalibrationFileError(f"{cal.path}: calibration is for robot {cal.robot!r}, not {robot.name!r}")
    if cal.kind == "bench":
        prior = bench_prior(robot, cal)
        return robot.with_springs(prior.spring_k, prior.spring_l0)
    entries = _edge_entries(robot, cal)
    k, l0 = robot.spring_k.copy(), robot.spring_l0.copy()
    for e, entry in enumerate(entries):
        for key in ("spring_k_N_per_m", "spring_l0_m"):
            if len(entry[key]) != robot.springs_per_edge:
                raise CalibrationFileError(f"{cal.path}: key 'edges.{robot.edge_name(e)}.{key}': {len(entry[key])} "
                                           f"values, edge has {robot.springs_per_edge} springs")
        k[e], l0[e] = entry["spring_k_N_per_m"], entry["spring_l0_m"]
        if offsets:
            if entry.get("gain", 0.0) != 0.0:
                raise CalibrationFileError(f"{cal.path}: edge {robot.edge_name(e)} has an actuator gain: its zero "
                                           f"offset cannot be folded into l0; use true_actuation(cal, robot, d)")
            l0[e] += entry["zero_offset_m"] / robot.springs_per_edge
    return robot.with_springs(k, l0)


def _edge_entries(robot, cal: Calibration) -> list[dict]:
    """The [edges] tables of an in-robot calibration in the robot's edge order; every edge required."""
    if cal.kind != "in-robot":
        raise CalibrationFileError(f"{cal.path}: a {cal.kind} calibration has no per-edge actuator conversions")
    numbering = cal.header.get("numbering", robot.numbering)
    found = {}
    for name, entry in cal.doc["edges"].items():
        try:
            found[robot.parse_edge(name, numbering)] = entry
        except TenslabError as exc:
            raise CalibrationFileError(f"{cal.path}: key 'edges.{name}': {exc}") from None
    missing = [robot.edge_name(e, numbering) for e in range(robot.n_edges) if e not in found]
    if missing:
        raise CalibrationFileError(f"{cal.path}: table [edges] lacks edge(s) {', '.join(missing[:5])}"
                                   + (" ..." if len(missing) > 5 else ""))
    return [found[e] for e in range(robot.n_edges)]


def true_actuation(cal: Calibration, robot, d) -> np.ndarray:
    """True actuator lengths for lengths commanded through the conversions used while recording."""
    entries = _edge_entries(robot, cal)
    d = np.asarray(d, float)
    offset = np.array([e["zero_offset_m"] for e in entries])
    gain = np.array([e.get("gain", 0.0) for e in entries])
    d_ref = np.array([e["d_ref_m"] for e in entries])
    return d + offset + gain * (d - d_ref)


def driver_conversions(cal: Calibration, robot) -> list[dict] | None:
    """Per edge the corrected driver conversion (fields of the driver's LinearCalibration or
    SpoolCalibration), or None when the recording did not say which conversions it used."""
    entries = _edge_entries(robot, cal)
    if not all("driver" in e for e in entries):
        return None
    return [dict(e["driver"]) for e in entries]


def driver_calibrations(cal: Calibration, robot) -> list | None:
    """The driver's per-edge calibration objects (LinearCalibration or SpoolCalibration) for
    `RobotDriver(link, robot, calibrations=...)`, or None when the file has no conversions."""
    from ..drivers.edges import LinearCalibration, SpoolCalibration
    conversions = driver_conversions(cal, robot)
    if conversions is None:
        return None
    kind = LinearCalibration if robot.edge_kind == "linear-actuator" else SpoolCalibration
    try:
        return [kind(**fields) for fields in conversions]
    except (TypeError, ValueError, TenslabError) as exc:  # a missing field, a bad value
        raise CalibrationFileError(f"{cal.path}: a driver conversion does not fit a {kind.__name__}: {exc}") from None
