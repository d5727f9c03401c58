"""Potential and actuation energy (docs/paper.md eq 15) in two named conventions.

* ``springs``: eq 15 over every physical spring (the six-rod has two cords per edge), the
  energy actually stored in the robot;
* ``paper_edge``: eq 15 applied to the whole node-to-node edge length, one member per edge,
  ignoring the actuator or string: what the paper's printed energies use.

Actuation energy = PE(deformed) - PE(neutral), each convention on its own.
"""

from __future__ import annotations

import numpy as np

CONVENTIONS = {
    "springs": "eq 15 over every physical spring",
    "paper_edge": "eq 15 on the whole edge length, one member per edge (the paper's printed convention)",
}


def energies(batch) -> dict[str, np.ndarray]:
    """Potential energy per sample in both conventions, J."""
    return {"springs": batch.energy_springs, "paper_edge": batch.energy_paper_edge}


def actuation_energies(batch, neutral) -> dict[str, np.ndarray]:
    """PE(deformed) - PE(neutral), J; `neutral` is the relaxed neutral (a batch of one)."""
    return {name: value - energies(neutral)[name][0] for name, value in energies(batch).items()}
