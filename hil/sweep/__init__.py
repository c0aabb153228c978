"""Sweeps and calibration at scale: specs, the case function, engines, results and reports."""
