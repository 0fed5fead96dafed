"""SUMO (Eclipse SUMO, ``pip install -e '.[sumo]'``) as a back end: emission models
(``eco_torchrl.sumo.emissions``) and co-simulation (``eco_torchrl.sumo.cosim``).
``sumo_home()``, ``sumo_tool(name)`` and ``have_sumo()`` say whether and where it is installed:
the one place both back ends find SUMO's binaries."""

from __future__ import annotations

import shutil
from pathlib import Path

from ..params import EcoError
from ..physics.fuel_models import sumo_home


class SumoError(EcoError, RuntimeError):
    """SUMO is missing, a tool failed, or a scenario is not supported; the message says which."""


def sumo_tool(name: str) -> Path:
    """The path of SUMO's binary ``name`` (``sumo``, ``netconvert``, ``emissionsDrivingCycle``):
    under ``sumo_home()/bin`` (which prefers a directory with binaries), else on the PATH."""
    home = sumo_home()
    for n in (name, name + ".exe"):
        if home is not None and (home / "bin" / n).is_file():
            return home / "bin" / n
    found = shutil.which(name)
    if found:
        return Path(found)
    raise SumoError(f"SUMO tool '{name}' not found (pip install -e '.[sumo]' or set SUMO_HOME)")


def have_sumo() -> bool:
    """SUMO's data and its ``emissionsDrivingCycle`` tool are installed."""
    if sumo_home() is None:
        return False
    try:
        sumo_tool("emissionsDrivingCycle")
    except SumoError:
        return False
    return True


__all__ = ["SumoError", "sumo_home", "sumo_tool", "have_sumo"]
