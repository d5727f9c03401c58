"""Calibration: bench spring fits, the in-robot fit, calibration files (docs/calibration.md)."""
