"""Stress suite: seeded scenario families, collision avoidability, falsification (``python -m eco_torchrl.stress``)."""

from .scenarios import FAMILIES, build_arrays, build_events, sample
from .suite import Policy, StressConfig, load_events, run_suite, save_events, summarise

__all__ = ["FAMILIES", "build_arrays", "build_events", "sample", "Policy", "StressConfig", "load_events",
           "run_suite", "save_events", "summarise"]
