"""Real vehicles' energy: NREL FASTSim 3 (``pip install -e '.[fastsim]'``) as a back end.

FASTSim simulates a vehicle's powertrain (engine, motor, battery, transmission, auxiliaries) along a
speed trace, from the published vehicle files it ships (``fastsim.Vehicle.list_resources()``):
conventional cars (2012 Ford Fusion), hybrids (2016 Toyota Prius, 2021 Hyundai Sonata Hybrid) and
electric cars (2022 Tesla Model 3, 2016 Nissan Leaf, 2020 Chevrolet Bolt). ``fastsim_energy`` runs
it on the rows' trajectories (``fuel_models=[..., fastsim:<vehicle>]``, ``eco_torchrl.evaluation.fuel``)."""

from __future__ import annotations

import importlib.util

from ..params import EcoError


class FastsimError(EcoError, RuntimeError):
    """FASTSim is missing, a vehicle is unknown, or a simulation failed; the message says which."""


def have_fastsim() -> bool:
    """NREL FASTSim's Python package is installed."""
    try:
        return importlib.util.find_spec("fastsim") is not None
    except (ImportError, ValueError):
        return False
