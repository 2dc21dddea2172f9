"""Sine-sweep measurement: shared by the simulated and the real audio backends."""

from roomhear_svc.measurement.sweep import Sweep, SweepConfig, deconvolve

__all__ = ["Sweep", "SweepConfig", "deconvolve"]
