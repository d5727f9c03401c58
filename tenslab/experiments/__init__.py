"""Experiment definitions (files) and their schema; shipped data of the paper's experiments."""

from pathlib import Path

DATA = Path(__file__).parent / "data"
