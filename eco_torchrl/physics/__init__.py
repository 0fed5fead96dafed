"""Pure tensor functions: VT-Micro fuel, safety/comfort indicators, reward terms, IDM, kinematics
(``IDMParams`` lives in ``params.py``, with every typed setting)."""

from ..params import IDMParams
from .fuel import vt_micro_fuel_rate
from .idm import idm_acceleration, simulate
from .indicators import (
    f_fuel,
    f_headway,
    f_jerk,
    f_ttc,
    jerk,
    lognormal_pdf,
    time_headway,
    ttc,
)
from .kinematics import realised_accel, step_kinematics
from .metrics import valid_mask

__all__ = [
    "vt_micro_fuel_rate",
    "IDMParams",
    "idm_acceleration",
    "simulate",
    "step_kinematics",
    "realised_accel",
    "valid_mask",
    "ttc",
    "time_headway",
    "jerk",
    "lognormal_pdf",
    "f_ttc",
    "f_headway",
    "f_jerk",
    "f_fuel",
]
