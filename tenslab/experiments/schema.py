"""The experiment file's schema: every table, key, type, default and rule (docs/experiment-format.md).

One table here drives both the checking and the defaults, so a key the loader accepts is a
key this table documents. `check_table` refuses unknown keys and wrong types by name.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from ..errors import TenslabError

REQUIRED = object()
SOURCES = ("firmware", "mocap", "manual")
SCENES = ("form-finding", "ground", "standing", "dynamic")
GROUND_SCENES = ("ground", "standing", "dynamic")  # scenes with a ground: base polygon, GCoM, heuristic, landing
DYNAMIC_KEYS = ("friction", "ramp_s", "settle_s", "recover_s")  # [scene] keys of the dynamic scene only
ON_TIMEOUT = ("continue", "abort")
ON_WRONG_BASE = ("stop", "skip", "continue")
PRIMITIVES = ("forward", "left", "right")
# The stages of a step (PAPER.md "Steps"); the measured ones are those the robot holds still in.
STAGES = ("rest", "deformation", "rotation", "strike", "recovery")
MEASURED_STAGES = ("rest", "deformation", "recovery")


class ExperimentFileError(TenslabError):
    """An experiment file is missing, malformed, or does not fit its robot or policies."""


@dataclasses.dataclass(frozen=True)
class Key:
    name: str
    kind: str  # "str", "float", "int", "bool", "str-list"
    default: Any
    help: str
    choices: tuple | None = None
    minimum: float | None = None  # inclusive lower bound for numbers
    positive: bool = False  # strictly > 0
    maximum: float | None = None  # inclusive upper bound for numbers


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
    ),
    "motion": (
        Key("ramp_speed_m_per_s", "float", 0.05, "actuator speed while moving to a new length", positive=True),
    ),
    "settle": (
        # 5 x the simulated sensors' 1 mm rms noise: a still robot's window (7 readings of 24 edges
        # at the default hold and poll) spreads less than this in 84 % of polls, 0.5 mm in none
        Key("tolerance_m", "float", 0.005, "settled when every edge length varies less than this (default: 5 "
                                           "times the simulated sensors' 1 mm noise) ...", positive=True),
        Key("hold_s", "float", 0.3, "... for this long", minimum=0.0),
        Key("timeout_s", "float", 10.0, "give up waiting after this long", positive=True),
        Key("poll_s", "float", 0.05, "time between two readings of the sensors", positive=True),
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
            minimum=1, maximum=100),
    ),
    "scene": (
        Key("model", "str", "form-finding", "form-finding: the shape alone; ground: also the base polygon, "
                                            "the GCoM, the heuristic and the predicted landing; standing: as "
                                            "ground, with the shape standing on its base under its own weight "
                                            "(gravity and ground contact in the solver); dynamic: as ground, "
                                            "and the landing of every deformation simulated on the MuJoCo "
                                            "plant (tenslab policy roll)", choices=SCENES),
        # the dynamic scene's roll (tenslab.physics.rolling.RollSettings; None: policy roll's defaults)
        Key("friction", "float", None, "dynamic: the floor's friction coefficient (default 0.8)", minimum=0.0),
        Key("ramp_s", "float", None, "dynamic: seconds over which the simulated actuation goes from the neutral "
                                     "to the policy (default 5)", positive=True),
        Key("settle_s", "float", None, "dynamic: seconds simulated after the ramp (default 4)", minimum=0.0),
        Key("recover_s", "float", None, "dynamic: a recovery stage in the simulation: back to the neutral over "
                                        "this many seconds as soon as it tips (default: none)", positive=True),
    ),
    "faults": (
        Key("retries", "int", 3, "consecutive failed sensor readings tolerated (each logged) before the run "
                                 "stops safely", minimum=0),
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
    Key("count", "int", 1, "primitive: number of steps", minimum=1),
    Key("repeat", "int", 1, "how many times to run this step", minimum=1),
    Key("recover", "bool", True, "go back to neutral after the step (false: chain straight into the next step)"),
    Key("ramp_speed_m_per_s", "float", None, "override of motion.ramp_speed_m_per_s for this step", positive=True),
)
STEP_KINDS = ("policy", "chain", "primitive")


def check_table(table: Any, keys: tuple[Key, ...], where: str, source: str) -> dict:
    """The table's values with defaults filled in; ExperimentFileError naming the bad key."""
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise ExperimentFileError(f"{source}: key '{where}': expected a table, got {_show(table)}")
    known = {k.name: k for k in keys}
    for name in table:
        if name not in known:
            raise ExperimentFileError(f"{source}: key '{where}.{name}': unknown key "
                                      f"(allowed: {', '.join(known)})")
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


def _check_value(value, key: Key, path: str, source: str):
    def fail(why):
        raise ExperimentFileError(f"{source}: key '{path}': {why}")

    if key.kind == "str":
        if not isinstance(value, str) or not value:
            fail(f"expected a non-empty string, got {_show(value)}")
    elif key.kind == "bool":
        if not isinstance(value, bool):
            fail(f"expected true or false, got {_show(value)}")
    elif key.kind == "str-list":
        if not (isinstance(value, list) and value and all(isinstance(v, str) and v for v in value)):
            fail(f"expected a non-empty list of strings, got {_show(value)}")
    else:
        ok_type = int if key.kind == "int" else (int, float)
        if isinstance(value, bool) or not isinstance(value, ok_type) or not math.isfinite(value):
            fail(f"expected {'an integer' if key.kind == 'int' else 'a number'}, got {_show(value)}")
        if key.positive and not value > 0:
            fail(f"must be > 0, got {value}")
        if key.minimum is not None and value < key.minimum:
            fail(f"must be >= {key.minimum:g}" + (f" and <= {key.maximum:g}" if key.maximum is not None else "")
                 + f", got {value}")
        if key.maximum is not None and value > key.maximum:
            fail(f"must be <= {key.maximum:g}" + (f" and >= {key.minimum:g}" if key.minimum is not None else "")
                 + f", got {value}")
        value = float(value) if key.kind == "float" else int(value)
    if key.choices is not None and value not in key.choices:
        fail(f"{value!r} is not one of {', '.join(key.choices)}")
    return value


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
