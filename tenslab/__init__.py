"""tenslab: the lab companion for cable-driven spherical tensegrity robots."""

__version__ = "0.1.0"
