"""Offline synthesis: gains, invariant terminal sets, controllable families, coordination data."""
from .gains import lqr_gain
from .invariant import max_rpi, min_rpi
from .family import Family, controllable_family, one_step_set

__all__ = ["lqr_gain", "max_rpi", "min_rpi", "Family", "controllable_family", "one_step_set"]
