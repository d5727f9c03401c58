"""Synthetic truth for calibration without hardware: hidden spring and actuator parameters,
bench samples drawn from them, and a measurer that relaxes the "true" robot with the solver.

`hidden_parameters(robot, seed)` mirrors the simulated robot's (`tenslab.sim.twin`): per-spring
k +-5 %, l0 +-2 mm, per-actuator zero offsets +-2 mm, and on spool robots spool radii +-1 %
(a gain on the string length, about the channel's zero at d_min) and motor-current
constants +-5 % with +-0.5 N of offset (what a tension read through the nominal conversion
is off by). The fit never sees these numbers; tests compare against them. `SolverMeasurer`
implements the same `measure(d, repeats)` protocol as the driver-backed measurer
(`tenslab.calibration.record.DriverMeasurer`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .record import Readings


@dataclasses.dataclass(frozen=True)
class HiddenParameters:
    """The truth a calibration should find (SI). True actuator length for a commanded d:
    d + zero_offset + gain * (d - d_zero); a tension reading: tension_gain * T + tension_offset."""

    spring_k: np.ndarray  # [E, S] N/m
    spring_l0: np.ndarray  # [E, S] m
    zero_offset: np.ndarray  # [E] m, at d = d_zero
    gain: np.ndarray  # [E]
    d_zero: np.ndarray  # [E] m: where the gain pivots (a spool channel's count 0)
    tension_gain: np.ndarray  # [E] reading / true tension
    tension_offset: np.ndarray  # [E] N

    @property
    def k_eff(self) -> np.ndarray:
        return 1.0 / np.sum(1.0 / self.spring_k, axis=1)

    def true_d(self, d) -> np.ndarray:
        return d + self.zero_offset + self.gain * (d - self.d_zero)

    def rest_at(self, d) -> np.ndarray:
        """The effective rest offset c_e at actuation d: slack length - d."""
        return self.spring_l0.sum(axis=1) + self.true_d(d) - d


def hidden_parameters(robot, seed: int, k_spread: float = 0.05, l0_spread: float = 0.002,
                      offset_spread: float = 0.002, gain_spread: float | None = None,
                      tension_gain_spread: float = 0.05, tension_offset_spread: float = 0.5) -> HiddenParameters:
    """Uniform deviations from the robot's nominal (module docstring); deterministic in `seed`."""
    rng = np.random.default_rng([seed, 5])  # stream 5: calibration's own, apart from other seeds
    shape, n = robot.spring_k.shape, robot.n_edges
    spool = robot.edge_kind == "spool"
    gain_spread = (0.01 if spool else 0.0) if gain_spread is None else gain_spread
    return HiddenParameters(
        spring_k=robot.spring_k * (1.0 + rng.uniform(-k_spread, k_spread, shape)),
        spring_l0=robot.spring_l0 + rng.uniform(-l0_spread, l0_spread, shape),
        zero_offset=rng.uniform(-offset_spread, offset_spread, n),
        gain=rng.uniform(-gain_spread, gain_spread, n),
        d_zero=robot.d_min.copy(),
        tension_gain=1.0 / (1.0 + rng.uniform(-tension_gain_spread, tension_gain_spread, n)),
        tension_offset=rng.uniform(-tension_offset_spread, tension_offset_spread, n))


def bench_samples(k: float, l0: float, seed: int, *, n: int = 80, stretch_max: float = 0.05,
                  slack_below: float = 0.01, force_noise: float = 0.1, length_noise: float = 1e-4,
                  outlier_fraction: float = 0.05, outlier_force: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    """A load-cell run: lengths from l0 - slack_below to l0 + stretch_max, Gaussian noise on
    force and length, and a fraction of gross outliers (slips and spikes up to outlier_force N)."""
    rng = np.random.default_rng(seed)
    true_length = np.sort(rng.uniform(l0 - slack_below, l0 + stretch_max, n))
    force = k * np.maximum(true_length - l0, 0.0) + rng.normal(0.0, force_noise, n)
    length = true_length + rng.normal(0.0, length_noise, n)
    bad = rng.choice(n, size=max(1, int(round(outlier_fraction * n))), replace=False)
    force[bad] += rng.uniform(-outlier_force, outlier_force, len(bad))
    return length, force


class SolverMeasurer:
    """Measures a robot with hidden parameters by relaxing it: `measure(d, repeats)` -> Readings.

    Lengths get Gaussian noise of `length_noise` m per reading; with `tensions`, spool edges
    also report tension as read through the nominal current conversion (`tension_noise` N).
    With `base` (a polygon, node indices) the robot stands on it on the floor under its weight
    (the solver's standing scene) and reports the nodes touching the floor, as ground contacts do.
    """

    def __init__(self, robot, truth: HiddenParameters, *, seed: int = 0, length_noise: float = 1e-3,
                 tensions: bool = False, tension_noise: float = 0.2, options=None, base=None):
        """options: SolverOptions of the true robot's relaxations (default the calibration's, precise)."""
        self.base = None if base is None else tuple(base)
        from ..relax.options import CALIBRATION_PRESET, SolverOptions
        self.robot, self.truth = robot, truth
        self.options = options or SolverOptions.preset(CALIBRATION_PRESET)
        self.length_noise, self.tension_noise = length_noise, tension_noise
        self.tensions = tensions
        self.rng = np.random.default_rng(seed)

    def exact(self, d):
        """The noise-free relaxed batch of the true robot for commanded d [B, E]."""
        from .stance import Stance
        truth = self.truth
        d = np.atleast_2d(d)
        stance = Stance() if self.base is None else Stance("standing", (self.base,) * len(d))
        batch = stance.relax(self.robot, truth.true_d(d), options=self.options, k_eff=truth.k_eff,
                             l0_sum=truth.spring_l0.sum(axis=1))
        if not batch.converged.all():
            raise RuntimeError(f"true robot did not relax: {batch[int(np.argmin(batch.converged))].message}")
        return batch

    def measure(self, d, repeats: int = 1) -> Readings:
        d = np.atleast_2d(np.asarray(d, float))
        batch = self.exact(d)
        shape = (len(d), repeats, self.robot.n_edges)
        lengths = batch.lengths[:, None, :] + self.rng.normal(0.0, self.length_noise, shape)
        tensions = None
        if self.tensions:
            reading = self.truth.tension_gain * batch.tensions + self.truth.tension_offset
            tensions = reading[:, None, :] + self.rng.normal(0.0, self.tension_noise, shape)
        ground = None
        if self.base is not None:  # the nodes the floor holds: what ground-contact sensors report
            from .stance import ON_FLOOR_M
            ground = [tuple(int(n) for n in np.flatnonzero(z <= ON_FLOOR_M)) for z in batch.positions[..., 2]]
        return Readings(lengths=lengths, tensions=tensions, ground=ground)
