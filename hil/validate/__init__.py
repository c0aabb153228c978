"""Validation against measurements and the paper: dynamometer data, comparison, the paper report."""
