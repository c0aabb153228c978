"""Calibration data: motor efficiency maps, torque envelopes and their compiled lookups; numbers
only.

Both the plant (its motor model) and the VCU (the map it optimises over) hold such data; this
package imports neither of them, so each keeps its own copy without linking against the other.
"""
