"""Actuators that move at a finite speed towards their targets, in firmware units.

Motion is piecewise linear in time, so positions are exact at any instant the firmware asks
about (a reading mid-move, the moment a watchdog trips) however seldom it is asked. A
jammed ("stalled") channel stops where it was when it jammed and stays there while driven.
"""

from __future__ import annotations

import numpy as np


class Motion:
    def __init__(self, positions, speed, t: float):
        self.p0 = np.array(positions, dtype=float)  # positions at time t0
        self.t0 = float(t)
        self.target = self.p0.copy()
        self.speed = np.broadcast_to(np.asarray(speed, dtype=float), self.p0.shape).copy()  # units / s
        self.jammed_since = np.full(self.p0.shape, np.inf)

    def positions(self, t: float) -> np.ndarray:
        driven = np.clip(np.minimum(t, self.jammed_since) - self.t0, 0.0, None)  # time each motor could move
        reach = self.speed * driven
        return self.p0 + np.clip(self.target - self.p0, -reach, reach)

    def set_targets(self, t: float, targets) -> None:
        self.p0 = self.positions(t)
        self.t0 = float(t)
        self.target = np.array(targets, dtype=float)

    def hold(self, t: float) -> None:
        """Stop every channel where it is now."""
        self.set_targets(t, self.positions(t))

    def driven(self, t: float) -> np.ndarray:
        """Channels not yet at their targets (moving, or driven against a jam)."""
        return np.abs(self.target - self.positions(t)) > 1e-9

    def jammed(self, t: float) -> np.ndarray:
        return (self.jammed_since <= t) & self.driven(t)

    def jam(self, channel: int, t: float, jammed: bool = True) -> None:
        self.set_targets(t, self.target)  # re-base the motion at t
        self.jammed_since[channel] = t if jammed else np.inf

    def stall_detected_at(self, stall_time: float) -> float:
        """When the firmware notices a driven channel making no progress (inf: never)."""
        jammed = np.isfinite(self.jammed_since)
        since = np.maximum(self.jammed_since, self.t0)
        travelled = self.speed * (since - self.t0)  # before the jam
        unreached = np.abs(self.target - self.p0) > travelled + 1e-9
        since = since[jammed & unreached]
        return float(since.min() + stall_time) if since.size else np.inf
