"""The robot-file parameters a sweep can vary, and a design = the base robot with them changed.

Keys are the robot file's own (docs/robot-format.md), so a design reads like the file that
would build it. Only parameters that change what the sweep's tasks compute are accepted: the
searches are quasi-static (form-finding, docs/paper.md eqs 3-14) with equal node masses, so mass
and payload change only what a dynamic `roll` task computes (tasks.py: the policy's step on
the MuJoCo plant) and are refused in a sweep without one. `payload_kg` is not a robot-file
key (the plant's PlantOptions.payload_kg: a point mass at the centre); `payload_of` gives it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..checks import outside
from ..errors import TenslabError
from ..robots.validate import range_of

SPRING_FIELDS = ("k_N_per_m", "l0_m")
PAYLOAD = (0.0, 100.0, "kg")  # a point mass at the centre (PlantOptions.payload_kg)
KEYS = {
    "spring.k_N_per_m": "stiffness of every spring, N/m",
    "spring.l0_m": "rest length of every spring, m",
    "spring_overrides.A-B.k_N_per_m": "stiffness of the springs of edge A-B (labels in the robot's numbering), N/m",
    "spring_overrides.A-B.l0_m": "rest length of the springs of edge A-B, m",
    "robot.rod_length_m": "rod length, m (every geometry scaled with it)",
    "actuation.min_m": "shortest actuation of every edge, m",
    "actuation.max_m": "longest actuation of every edge (greedy's neutral), m",
    "actuation.neutral_m": "neutral actuation of every edge (MGMC's start, the actuation energy's zero), m",
}
DYNAMIC = {  # what only a roll task (on the plant, under gravity) is changed by
    "robot.total_mass_kg": "total mass, shared by the rods, kg (roll tasks only)",
    "robot.rod_mass_kg": "mass of every rod, kg (roll tasks only)",
    "payload_kg": "a point mass at the centre hung from every node, kg (roll tasks only)",
}


def allowed_text(dynamic: bool = False) -> str:
    return "; ".join(f"{k} ({v})" for k, v in (KEYS | DYNAMIC if dynamic else KEYS).items())


def check_key(robot, key: str, dynamic: bool = False) -> None:
    """TenslabError naming the allowed keys unless `key` is a parameter of `robot` a sweep can vary;
    dynamic: the sweep has a roll task, so mass and payload are parameters too."""
    if key in KEYS and "A-B" not in key:
        return
    if key in DYNAMIC:
        if dynamic:
            return
        raise TenslabError(f"{key} changes nothing the quasi-static searches compute (equal node masses, no "
                           f"gravity in form-finding); only a dynamic roll task uses it (add a [[tasks]] "
                           f"table with kind = \"roll\")")
    parts = key.split(".")
    if len(parts) == 3 and parts[0] == "spring_overrides" and parts[2] in SPRING_FIELDS:
        robot.parse_edge(parts[1])  # names the edge if it is not a cable
        return
    raise TenslabError(f"unknown parameter {key!r} (allowed: {allowed_text(dynamic)})")


def payload_of(design: dict) -> float:
    """The design's payload at the centre, kg (0 unless swept)."""
    return float(design.get("payload_kg", 0.0))


def apply(robot, design: dict):
    """The base robot with a design's parameters set; TenslabError if they make no robot."""
    k, l0 = robot.spring_k.copy(), robot.spring_l0.copy()
    d_min, d_max, neutral = robot.d_min.copy(), robot.d_max.copy(), robot.d_neutral.copy()
    rod_length, geometries, total_mass = robot.rod_length, robot.geometries, robot.total_mass
    for key, value in design.items():
        # the robot file's own ranges (robots/validate.py); the payload is the plant's, none is allowed
        problem = outside(value, *(PAYLOAD if key == "payload_kg" else range_of(key)))
        if problem:
            raise TenslabError(f"{key} = {problem}")
        if key == "payload_kg":
            continue
        parts = key.split(".")
        if key == "spring.k_N_per_m":
            k[:] = value
        elif key == "spring.l0_m":
            l0[:] = value
        elif parts[0] == "spring_overrides":
            target = k if parts[2] == "k_N_per_m" else l0
            target[robot.parse_edge(parts[1])] = value
        elif key == "actuation.min_m":
            d_min[:] = value
        elif key == "actuation.max_m":
            d_max[:] = value
        elif key == "actuation.neutral_m":
            neutral[:] = value
        elif key == "robot.rod_length_m":
            # A rod length is a scale of the whole shape: start geometries scale with it.
            scale = value / robot.rod_length
            rod_length, geometries = value, {n: g * scale for n, g in robot.geometries.items()}
        elif key == "robot.total_mass_kg":
            total_mass = value
        elif key == "robot.rod_mass_kg":
            total_mass = value * len(robot.rods)  # the rods share the total equally (docs/robot-format.md)
    if not np.all(d_min < d_max):
        raise TenslabError(f"actuation.min_m ({d_min[0]}) must be below actuation.max_m ({d_max[0]})")
    if not np.all((d_min <= neutral) & (neutral <= d_max)):
        raise TenslabError(f"actuation.neutral_m ({neutral[0]}) is outside [{d_min[0]}, {d_max[0]}]")
    return dataclasses.replace(robot, spring_k=k, spring_l0=l0, d_min=d_min, d_max=d_max, d_neutral=neutral,
                               rod_length=rod_length, geometries=geometries, total_mass=total_mass)
