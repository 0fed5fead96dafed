"""SUMO (Eclipse SUMO, ``pip install -e '.[sumo]'``) as a back end: emission models
(``eco_torchrl.sumo.emissions``) and co-simulation.  ``sumo_home()`` / ``have_sumo()`` say whether
and where it is installed."""

from __future__ import annotations

from ..physics.fuel_models import sumo_home


def have_sumo() -> bool:
    """SUMO's data and its ``emissionsDrivingCycle`` tool are installed."""
    home = sumo_home()
    return home is not None and any((home / "bin" / n).is_file() for n in ("emissionsDrivingCycle", "emissionsDrivingCycle.exe"))


__all__ = ["sumo_home", "have_sumo"]
