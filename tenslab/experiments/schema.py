"""The experiment file's schema: every table, key, type, default and rule (docs/experiment-format.md).

One table here drives both the checking and the defaults, so a key the loader accepts is a
key this table documents. `check_table` refuses unknown keys and wrong types by name.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from ..checks import check_keys, outside, show
from ..errors import TenslabError
from ..scenes import GROUND_SCENES, SCENES  # noqa: F401 (the scene.model choices; defined below the model)

REQUIRED = object()
SOURCES = ("firmware", "mocap", "manual")
DYNAMIC_KEYS = ("friction", "ramp_s", "settle_s", "recover_s")  # [scene] keys of the dynamic scene only
ON_TIMEOUT = ("continue", "abort")
ON_WRONG_BASE = ("stop", "skip", "continue")
PRIMITIVES = ("forward", "left", "right")
# The stages of a step (docs/paper.md "Steps"); the measured ones are those the robot holds still in.
STAGES = ("rest", "deformation", "rotation", "strike", "recovery")
MEASURED_STAGES = ("rest", "deformation", "recovery")
# 0.1 mm/s (a 10 cm move in 17 min: slower never ends) .. 1 m/s (beyond any actuator tenslab drives)
SPEED = (1e-4, 1.0, "m/s")
SIM_S = (0.01, 600.0, "s")  # a simulated stage of the dynamic scene: at least one plant step, at most 10 min
MAX_UNITS = 10_000  # steps of one run (repeats and primitives counted): a run of days, not a typo of 1e9


class ExperimentFileError(TenslabError):
    """An experiment file is missing, malformed, or does not fit its robot or policies."""


@dataclasses.dataclass(frozen=True)
class Key:
    name: str
    kind: str  # "str", "float", "int", "bool", "str-list"
    default: Any
    help: str
    choices: tuple | None = None
    range: tuple | None = None  # numbers: (low, high, unit), inclusive, the physical range (checks.outside)


SECTIONS: dict[str, tuple[Key, ...]] = {
    "experiment": (
        Key("name", "str", None, "name of the experiment and of its run folders (default: the file's name)"),
        Key("description", "str", "", "free text"),
        Key("robot", "str", REQUIRED, "a shipped robot (six-rod, twelve-rod) or a robot .toml file"),
        Key("numbering", "str", None, "node numbering of edge and node labels in this file and its data "
                                      "files (default: the robot's own)"),
        Key("port", "str", None, "pyserial URL or device of the robot (default: sim://<robot>, the simulated "
                                 "robot); \"none\" for no robot (measurements from a file only)"),
        Key("calibration", "str", None, "a calibration .toml file the solver predicts with (default: the robot "
                                        "file's nominal springs)"),
        Key("calibration_serial", "str", None, "the firmware serial of a robot the calibration may be applied on "
                                               "although it was made on another (on purpose; default: only the "
                                               "robot it was made on)"),
    ),
    "motion": (
        Key("ramp_speed_m_per_s", "float", 0.05, "actuator speed while moving to a new length",
            range=SPEED),
    ),
    "settle": (
        # 5 x the simulated sensors' 1 mm rms noise: a still robot's window (7 readings of 24 edges
        # at the default hold and poll) spreads less than this in 84 % of polls, 0.5 mm in none
        Key("tolerance_m", "float", 0.005, "settled when every edge length varies less than this (default: 5 "
                                           "times the simulated sensors' 1 mm noise) ...", range=(1e-7, 0.1, "m")),
        Key("hold_s", "float", 0.3, "... for this long", range=(0.0, 600.0, "s")),
        Key("timeout_s", "float", 10.0, "give up waiting after this long", range=(0.01, 3600.0, "s")),
        Key("poll_s", "float", 0.05, "time between two readings of the sensors", range=(0.001, 10.0, "s")),
        Key("on_timeout", "str", "continue", "what a settle timeout does: measure anyway (and say so in the "
                                             "report) or stop the run", choices=ON_TIMEOUT),
    ),
    "measure": (
        Key("source", "str", "firmware", "where measured edge lengths come from", choices=SOURCES),
        Key("file", "str", None, "mocap: CSV of node positions; manual: CSV of edge lengths typed in by hand "
                                 "(\"table3\" is the paper's Table 3, shipped)"),
        Key("reference", "str", None, "a Table-3 style CSV (edge, simulated_cm, measured_cm) shown beside every "
                                      "deformation for comparison (\"table3\": the paper's)"),
        # 1..MAX_READINGS: 100 readings at the default 0.05 s poll are 5 s a stage, the noise cut 10x
        Key("readings", "int", 1, "firmware: each stage measured as the mean of this many readings, one a "
                                  "settle.poll_s apart (their spread goes in the report and the journal)",
            range=(1, 100, "")),
    ),
    "scene": (
        Key("model", "str", "form-finding", "form-finding: the shape alone; ground: also the base polygon, "
                                            "the GCoM, the heuristic and the predicted landing; standing: as "
                                            "ground, with the shape standing on its base under its own weight "
                                            "(gravity and ground contact in the solver); dynamic: as ground, "
                                            "and the landing of every deformation simulated on the MuJoCo "
                                            "plant (tenslab policy roll)", choices=SCENES),
        # the dynamic scene's roll (tenslab.physics.rolling.RollSettings; None: policy roll's defaults)
        Key("friction", "float", None, "dynamic: the floor's friction coefficient (default 0.8)",
            range=(0.0, 10.0, "")),
        Key("ramp_s", "float", None, "dynamic: seconds over which the simulated actuation goes from the neutral "
                                     "to the policy (default 5)", range=SIM_S),
        Key("settle_s", "float", None, "dynamic: seconds simulated after the ramp (default 4)",
            range=(0.0, 600.0, "s")),
        Key("recover_s", "float", None, "dynamic: a recovery stage in the simulation: back to the neutral over "
                                        "this many seconds as soon as it tips (default: none)", range=SIM_S),
    ),
    "faults": (
        Key("retries", "int", 3, "consecutive failed sensor readings tolerated (each logged) before the run "
                                 "stops safely", range=(0, 100, "")),
        Key("on_wrong_base", "str", "stop", "what the run does when the robot's ground contacts show it on "
                                            "another base than the next policy's (it rolled on past, or "
                                            "fell short): stop safely, naming both; skip the policy where the "
                                            "robot stands on a later policy's base (of the step, or the next "
                                            "step's first) or where the policy lands, else stop; or go on as "
                                            "planned",
            choices=ON_WRONG_BASE),
    ),
}

STEP_KEYS: tuple[Key, ...] = (
    Key("name", "str", None, "label in the report (default: made from the policies)"),
    Key("policy", "str", None, "one policy: a shipped name or a policy .toml file"),
    Key("chain", "str-list", None, "policies applied one after the other without recovering in between "
                                   "(e.g. a CO then an OC policy: a COC step)"),
    Key("primitive", "str", None, "a motion primitive: a chain of COC steps", choices=PRIMITIVES),
    Key("policies", "str-list", None, "primitive: the policies it maps by symmetry (e.g. [CO, OC])"),
    Key("count", "int", 1, "primitive: number of steps", range=(1, 100, "")),
    Key("repeat", "int", 1, "how many times to run this step", range=(1, 1000, "")),
    Key("recover", "bool", True, "go back to neutral after the step (false: chain straight into the next step)"),
    Key("ramp_speed_m_per_s", "float", None, "override of motion.ramp_speed_m_per_s for this step",
        range=SPEED),
)
STEP_KINDS = ("policy", "chain", "primitive")


def check_table(table: Any, keys: tuple[Key, ...], where: str, source: str) -> dict:
    """The table's values with defaults filled in; ExperimentFileError naming the bad key."""
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise ExperimentFileError(f"{source}: key '{where}': expected a table, got {show(table)}")
    known = {k.name: k for k in keys}
    check_keys(table, known, f"{where}.", lambda key, why: _fail(source, key, why))
    out = {}
    for key in keys:
        path = f"{where}.{key.name}"
        if key.name not in table:
            if key.default is REQUIRED:
                raise ExperimentFileError(f"{source}: key '{path}' is missing: {key.help}")
            out[key.name] = key.default
            continue
        out[key.name] = _check_value(table[key.name], key, path, source)
    return out


def _fail(source: str, key: str, why: str):
    raise ExperimentFileError(f"{source}: key '{key}': {why}")


def _check_value(value, key: Key, path: str, source: str):
    def fail(why):
        _fail(source, path, why)

    if key.kind == "str":
        if not isinstance(value, str) or not value:
            fail(f"expected a non-empty string, got {show(value)}")
    elif key.kind == "bool":
        if not isinstance(value, bool):
            fail(f"expected true or false, got {show(value)}")
    elif key.kind == "str-list":
        if not (isinstance(value, list) and value and all(isinstance(v, str) and v for v in value)):
            fail(f"expected a non-empty list of strings, got {show(value)}")
    else:
        ok_type = int if key.kind == "int" else (int, float)
        if isinstance(value, bool) or not isinstance(value, ok_type) or not math.isfinite(value):
            fail(f"expected {'an integer' if key.kind == 'int' else 'a number'}, got {show(value)}")
        problem = outside(value, *key.range)
        if problem:
            fail(problem)
        value = float(value) if key.kind == "float" else int(value)
    if key.choices is not None and value not in key.choices:
        fail(f"{value!r} is not one of {', '.join(key.choices)}")
    return value

