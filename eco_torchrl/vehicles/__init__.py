"""Real vehicles' energy: NREL FASTSim 3 (``pip install -e '.[fastsim]'``) as a back end.

FASTSim simulates a vehicle's powertrain (engine, motor, battery, transmission, auxiliaries) along a
speed trace, from the published vehicle files it ships (``fastsim.Vehicle.list_resources()``):
conventional cars (2012 Ford Fusion), hybrids (2016 Toyota Prius, 2021 Hyundai Sonata Hybrid) and
electric cars (2022 Tesla Model 3, 2016 Nissan Leaf, 2020 Chevrolet Bolt). ``fastsim_energy`` runs
it on the rows' trajectories (``fuel_models=[..., fastsim:<vehicle>]``, ``eco_torchrl.evaluation.fuel``)."""

from __future__ import annotations

from ..physics.vehicle_energy import FastsimError, have_fastsim

__all__ = ["FastsimError", "have_fastsim"]
