"""Fuel models as pure tensor functions, and the one registry of them (reward and metrics).

Each model maps follower speed ``v`` (m/s) and acceleration ``a`` (m/s^2), elementwise, to a fuel
rate in its *native* unit (``FuelModel.unit``); ``FuelModel.grams`` converts that unit to grams.

- ``vt_micro``: VT-Micro (Ahn et al. 2002, ``physics/fuel.py``), mL/s, with the acceleration clipped
  to its validity range (``env.fuel_a_min/max``). Grams via ``PETROL_DENSITY_G_PER_L``.
- ``phemlight5``: SUMO's PHEMlight5 class ``PC_EU4_G`` (TU Graz; Euro-4 petrol passenger car), g/s.
  Any other PHEMlight5 class is ``"PHEMlight5/<class>"``.  The vehicle data and the fuel map are
  read at run time from SUMO's own data files (``$SUMO_HOME/data/emissions/PHEMlight5/<class>
  .PHEMLight.veh`` and ``<class>_FC.csv``), never retyped.  The computation follows SUMO's
  ``HelpersPHEMlight5::compute`` (SUMO 1.28): the acceleration is capped at the full-load
  acceleration, the power demand
      P = [(m+load) g (f0 + f1 v + f4 v^4) v + cw A rho/2 v^3 + (m k(v) + m_rot + load) a v] / 1000 / eta
          + p_aux P_rated   (kW)
  is clipped to the fuel map's power range, the fuel map (g/h per kW rated, over P / P_rated) is
  interpolated linearly, the idle value is used at v <= 0.5 m/s, and the fuel is **zero while
  coasting** (a below the engine-drag deceleration ``decel_coast(v)``).  k(v) is the rotational
  mass factor of the gear table.  The few constants that are not in the data files (they live in
  PHEMlight's C++ ``Constants.cpp``) are ``_PHEM5_CONSTANTS`` below; ``tests/test_fuel_models.py``
  checks the whole function against SUMO's ``emissionsDrivingCycle`` on a (v, a) grid (1 %).

HBEFA3, HBEFA4 and PHEMlight (v4) are not here: HBEFA's coefficients live only in SUMO's C++ source,
so those models are evaluated by running SUMO itself (``eco_torchrl.sumo.emissions``).
"""

from __future__ import annotations

import functools
import importlib.util
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch

from .. import DT
from ..params import EcoError
from .fuel import A_MAX, A_MIN, vt_micro_fuel_rate
from .vehicle_energy import energy_rate, vehicle_params

# Average petrol density (g/L): the value SUMO uses to turn PHEMlight's gasoline mass into volume
# (HelpersPHEMlight5.cpp, "average gasoline density of 742 g/l"). VT-Micro mL -> grams.
PETROL_DENSITY_G_PER_L = 742.0

# PHEMlight V5 constants that are not in the data files (PHEMlight's Constants.cpp, SUMO 1.28):
_PHEM5_CONSTANTS = dict(
    gravity=9.81,  # m/s^2
    air_density=1.182,  # kg/m^3
    drive_train_efficiency=0.9,  # all classes but coaches (0.8)
    zero_speed=0.5,  # m/s: at or below it the idle fuel value applies
    speed_decel_min=10 / 3.6,  # m/s: below it the coasting deceleration scales linearly to 0
)


def sumo_home() -> Path | None:
    """SUMO's installation directory: ``$SUMO_HOME``, else the ``eclipse-sumo`` package's
    ``sumo.SUMO_HOME`` (``pip install -e '.[sumo]'``); None when neither is there. A directory
    with SUMO's binaries wins over one with only its data (importing libsumo points SUMO_HOME at
    the ``sumo_data`` package, which has no binaries)."""
    homes = []
    env = os.environ.get("SUMO_HOME")
    if env:
        homes.append(Path(env))
    try:
        spec = importlib.util.find_spec("sumo")
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin:
        homes.append(Path(spec.origin).parent)
    homes = [h for h in homes if (h / "data" / "emissions").is_dir()]
    with_bin = [h for h in homes if (h / "bin").is_dir()]
    return (with_bin or homes or [None])[0]


def _interp(x: torch.Tensor, xp: torch.Tensor, fp: torch.Tensor) -> torch.Tensor:
    """Piecewise-linear interpolation of the table (xp ascending, fp), constant beyond its ends
    (PHEMlight's FindLowerUpperInPattern + Interpolate)."""
    xc = x.clamp(float(xp[0]), float(xp[-1]))
    hi = torch.searchsorted(xp, xc.contiguous(), right=True).clamp_(1, xp.numel() - 1)
    lo = hi - 1
    x0, x1, f0, f1 = xp[lo], xp[hi], fp[lo], fp[hi]
    return f0 + (xc - x0) / (x1 - x0) * (f1 - f0)


class Phemlight5:
    """PHEMlight5 fuel rate (g/s) of one vehicle class, from SUMO's data files (see the module doc)."""

    def __init__(self, data_dir: str | Path, emission_class: str = "PC_EU4_G"):
        data_dir = Path(data_dir)
        veh_file = data_dir / f"{emission_class}.PHEMLight.veh"
        fc_file = data_dir / f"{emission_class}_FC.csv"
        for f in (veh_file, fc_file):
            if not f.is_file():
                raise FileNotFoundError(f"PHEMlight5 class {emission_class!r}: {f} not found")
        veh = json.loads(veh_file.read_text(encoding="utf-8-sig"))
        vd, eng, rr, fld, tr = (
            veh[k] for k in ("VehicleData", "EngineData", "RollingResData", "FLDData", "TransmissionData")
        )
        if vd.get("CalcType", "Conv") != "Conv":
            raise ValueError(f"PHEMlight5 class {emission_class!r}: only conventional engines (CalcType Conv)")
        self.emission_class, self.fuel_type = emission_class, vd.get("FuelType", "D")
        self.mass, self.load, self.m_rot = float(vd["Mass"]), float(vd["Loading"]), float(vd["RedMassWheel"])
        self.cw_a = float(vd["Cw"]) * float(vd["A"])
        self.wheel_d = float(vd["WheelDiameter"])
        self.f = [float(rr.get(f"Fr{i}", 0.0)) for i in range(5)]
        ice = eng["ICEData"]
        self.p_rated, self.n_rated, self.n_idle = float(ice["Prated"]), float(ice["nrated"]), float(ice["Idling"])
        self.p_aux = float(veh.get("AuxiliariesData", {}).get("Pauxnorm", 0.0))
        self.pn_v0, self.pn_p0 = float(fld["P_n_max_v0"]) / 3.6, float(fld["P_n_max_p0"])
        self.pn_v1, self.pn_p1 = float(fld["P_n_max_v1"]) / 3.6, float(fld["P_n_max_p1"])
        t = lambda x: torch.tensor(x, dtype=torch.float64)  # noqa: E731
        self.drag_n, self.drag_p = t(fld["DragCurve"]["n_norm"]), t(fld["DragCurve"]["pe_drag_norm"])
        self.axle = float(tr["AxelRatio"])
        self.gear_v = t(tr["Transm"]["Speed"]) / 3.6
        self.gear_ratio, self.rot_mass = t(tr["Transm"]["GearRatio"]), t(tr["Transm"]["RotMassF"])
        rows = [ln.strip().split(",") for ln in fc_file.read_text(encoding="utf-8-sig").splitlines() if ln.strip()]
        fc_col = rows[0].index("FC")  # header: P_norm(rated),FC,FC_el,CO2; units; a comment; idle; the map
        idle = next(r for r in rows if r[0] == "idle")
        table = [r for r in rows[rows.index(idle) + 1 :]]
        self.fc_idle_g_h = float(idle[fc_col]) * self.p_rated
        self.fc_p = t([float(r[0]) for r in table]) * self.p_rated  # kW
        self.fc_g_h = t([float(r[fc_col]) for r in table]) * self.p_rated  # g/h
        self.source = str(data_dir)

    # -- the pieces of SUMO's computation, each elementwise over float64 tensors
    def _rot(self, v):
        return _interp(v, self.gear_v, self.rot_mass)

    def power_kw(self, v, a):
        """Engine power demand (kW) on the level, auxiliaries included, before the map's clip."""
        c = _PHEM5_CONSTANTS
        m = self.mass + self.load
        f0, f1, _, _, f4 = self.f
        p = m * c["gravity"] * (f0 + f1 * v + f4 * v**4) * v
        p = p + self.cw_a * c["air_density"] / 2 * v**3
        p = p + (self.mass * self._rot(v) + self.m_rot + self.load) * a * v
        return p / 1000 / c["drive_train_efficiency"] + self.p_aux * self.p_rated

    def max_accel(self, v):
        """Full-load acceleration (m/s^2) at speed v > 0."""
        p_norm = ((v - self.pn_v0) / (self.pn_v1 - self.pn_v0)).clamp(0, 1) * (self.pn_p1 - self.pn_p0) + self.pn_p0
        p_acc = p_norm * self.p_rated - self.power_kw(v, torch.zeros_like(v))
        return p_acc * 1000 / ((self.mass * self._rot(v) + self.m_rot + self.load) * v)

    def decel_coast(self, v):
        """The deceleration (m/s^2, negative) of a car rolling against engine drag: fuel is cut below it."""
        c = _PHEM5_CONSTANTS
        vmin = c["speed_decel_min"]
        vv = v.clamp_min(vmin)
        rot = self._rot(vv)
        i_tot = _interp(vv, self.gear_v, self.gear_ratio) * self.axle
        n = 30 * vv * i_tot / (self.wheel_d / 2 * math.pi)
        n_norm = (n - self.n_idle) / (self.n_rated - self.n_idle)
        f_mot = -_interp(n_norm, self.drag_n, self.drag_p) * self.p_rated * 1000 / vv / c["drive_train_efficiency"]
        f0, f1, f2, f3, f4 = self.f
        m = self.mass + self.load
        f_roll = (f0 + f1 * vv + (f2 * vv) ** 2 + (f3 * vv) ** 3 + (f4 * vv) ** 4) * m * c["gravity"]
        f_air = self.cw_a * c["air_density"] * 0.5 * vv**2
        dc = -(f_mot + f_roll + f_air) / (m * rot)
        return torch.where(v < vmin, v / vmin * dc, dc)

    def __call__(self, v: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Fuel rate in g/s, elementwise (in the dtype of ``v``; computed in float64)."""
        v = torch.as_tensor(v)
        out_dtype = v.dtype if v.is_floating_point() else torch.float64
        v = v.double().clamp_min(0.0)
        a = torch.as_tensor(a, device=v.device).double()
        v, a = torch.broadcast_tensors(v, a)
        moving = v > 0
        v_safe = torch.where(moving, v, torch.ones_like(v))
        a_c = torch.where(moving, torch.minimum(a, self.max_accel(v_safe)), torch.zeros_like(a))
        p = self.power_kw(v, a_c).clamp(float(self.fc_p[0]), float(self.fc_p[-1]))
        fc = _interp(p, self.fc_p, self.fc_g_h)
        zs = _PHEM5_CONSTANTS["zero_speed"]
        fc = torch.where(v <= zs, torch.full_like(fc, self.fc_idle_g_h), fc)
        coasting = (a_c < self.decel_coast(v)) & (v > zs)
        fc = fc.masked_fill(coasting, 0.0)
        return (fc / 3600.0).to(out_dtype)


@functools.lru_cache(maxsize=None)
def phemlight5(emission_class: str = "PC_EU4_G") -> Phemlight5:
    """The PHEMlight5 model of ``emission_class`` from the installed SUMO's data (cached)."""
    home = sumo_home()
    if home is None:
        raise FuelModelError(
            "phemlight5 reads SUMO's emission data: install it with pip install -e '.[sumo]' (or set SUMO_HOME)"
        )
    return Phemlight5(home / "data" / "emissions" / "PHEMlight5", emission_class)


class FuelModelError(EcoError, ValueError):
    """An unknown fuel model, or one whose data (SUMO) is not installed."""


@dataclass(frozen=True)
class FuelModel:
    """One fuel model. ``torch_rate(v, a, a_min, a_max)``: the torch implementation (native unit/s) or
    None when only SUMO computes it; ``sumo_class``: its SUMO emission class or None; ``grams``: grams
    per native unit; ``human_mean_rate``: the mean rate of the recorded humans on the paper split's 261
    training events (native unit/s; None if not measured), which scales the reward's fuel term;
    ``fastsim``: the FASTSim vehicle it simulates (``fastsim:<vehicle>``; energy in MJ, no grams:
    ``eco_torchrl.vehicles``), else None; ``vehicle``: the FASTSim vehicle whose file parameterises
    the torch power model (``power:<vehicle>``, ``physics/vehicle_energy.py``; its rate in W), else
    None."""

    name: str
    unit: str
    grams: float
    sumo_class: str | None = None
    torch_rate: Callable | None = None
    human_mean_rate: float | None = None
    fastsim: str | None = None
    vehicle: str | None = None

    @property
    def is_energy(self) -> bool:
        """An energy model of a real vehicle (MJ, no grams): FASTSim's simulation or the power model."""
        return self.fastsim is not None or self.vehicle is not None


def _vt_micro(v, a, a_min=A_MIN, a_max=A_MAX):
    return vt_micro_fuel_rate(v, a, a_min, a_max)


def _phem5(v, a, a_min=None, a_max=None):  # a clip is VT-Micro's; PHEMlight5 takes any a
    return phemlight5()(v, a)


# The short names of the issue (SUMO class in brackets). ``human_mean_rate``: measured by
# ``python -m eco_torchrl.fuel_report calibrate data=ngsim`` (tests/test_fuel_models.py re-measures it).
FUEL_MODELS: dict[str, FuelModel] = {
    "vt_micro": FuelModel("vt_micro", "mL", PETROL_DENSITY_G_PER_L / 1000.0, None, _vt_micro, 1.367498),
    "hbefa3": FuelModel("hbefa3", "mg", 1e-3, "HBEFA3/PC_G_EU4"),
    "hbefa4": FuelModel("hbefa4", "mg", 1e-3, "HBEFA4/PC_petrol_Euro-4"),
    "phemlight": FuelModel("phemlight", "mg", 1e-3, "PHEMlight/PC_G_EU4"),
    "phemlight5": FuelModel("phemlight5", "g", 1.0, "PHEMlight5/PC_EU4_G", _phem5, 0.6977967),
}
FASTSIM_PREFIX = "fastsim:"  # fastsim:<vehicle>: NREL FASTSim's simulation of one of its vehicle files
POWER_PREFIX = (
    "power:"  # power:<vehicle>: the torch power model (physics/vehicle_energy.py) with that file's parameters
)
# The recorded humans' mean rate (W) of ``power:<vehicle>`` (``energy_rate``: stored energy spent, the
# kinetic energy at what the car recovers of it) on the paper split's 261 training events,
# which scales the reward's F_fuel like the fuel models' human_mean_rate: measured by
# ``python -m eco_torchrl.fuel_report calibrate data=ngsim`` (tests/test_vehicle_energy.py re-measures them).
POWER_HUMAN_MEAN_W: dict[str, float] = {
    "2012_Ford_Fusion": 23597.34,
    "2016 Nissan Leaf 30 kWh thrml": 3173.634,
    "2016_TOYOTA_Prius_Two": 7721.216,
    "2020 Chevrolet Bolt EV thrml": 2691.158,
    "2021_Hyundai_Sonata_Hybrid_Blue_thrml": 8076.231,
    "2022 Tesla Model 3 RWD thrml": 3206.204,
    "2022_Renault_Zoe_ZE50_R135": 3791.406,
    "2026_Chrysler_Pacifica_Select": 36019.56,
    "2026_Chrysler_Pacifica_Select_thrml": 36019.56,
}
REWARD_FUEL_MODELS = tuple(k for k, m in FUEL_MODELS.items() if m.torch_rate is not None and m.human_mean_rate)
MIX_PREFIX = "mix:"  # mix:<w>*<model>+<w>*<model>...: a weighted sum of reward models, each at VT-Micro's scale


def mix_parts(name: str) -> list[tuple[float, str]]:
    """The (weight, model) terms of ``mix:<w>*<model>+...``; each model one that can drive the reward."""
    body = name[len(MIX_PREFIX) :]
    parts = []
    for term in body.split("+") if body.strip() else []:
        w, star, model = term.partition("*")
        try:
            weight = float(w)
        except ValueError:
            weight = math.nan
        if not star or not model.strip() or not weight >= 0 or model.startswith(MIX_PREFIX):
            raise FuelModelError(f"{name!r}: each term is <weight >= 0>*<model>, e.g. mix:0.5*vt_micro+0.5*phemlight5")
        parts.append((weight, model.strip()))
    if not parts or sum(w for w, _ in parts) <= 0:
        raise FuelModelError(
            f"{name!r}: name at least one model with a weight > 0, e.g. mix:0.5*vt_micro+0.5*phemlight5"
        )
    return parts


_BUILT: dict[str, FuelModel] = {}  # a mix or a power model, built once per name (a dict: torch.compile traces it)


def fuel_model(name: str) -> FuelModel:
    """The registry entry of ``name``: a short name (``FUEL_MODELS``) or any SUMO emission class
    ``"<model>/<class>"`` (e.g. ``HBEFA4/PC_diesel_Euro-6``, evaluated by SUMO; a ``PHEMlight5/<class>``
    also has the torch implementation), or ``fastsim:<vehicle>`` (a FASTSim vehicle file's name, with
    or without ``.yaml``; whether FASTSim has it is checked where it runs, ``evaluation.fuel``)."""
    if name in FUEL_MODELS:
        return FUEL_MODELS[name]
    if name in _BUILT:
        return _BUILT[name]
    if name.startswith(FASTSIM_PREFIX):
        vehicle = name[len(FASTSIM_PREFIX) :].strip()
        if not vehicle:
            raise FuelModelError(f"{name!r}: name the vehicle, e.g. fastsim:2012_Ford_Fusion")
        return FuelModel(name, "MJ", float("nan"), fastsim=vehicle)
    if name.startswith(MIX_PREFIX):
        parts = [(w, m, reward_scale_factor(m)) for w, m in mix_parts(name)]

        def mixed(v, a, a_min=A_MIN, a_max=A_MAX, _parts=tuple(parts)):  # VT-Micro mL/s-equivalents
            return sum(w * fuel_rate(m, v, a, a_min, a_max) / k for w, m, k in _parts)

        vt = FUEL_MODELS["vt_micro"].human_mean_rate
        m = FuelModel(name, "mL", float("nan"), torch_rate=mixed, human_mean_rate=vt * sum(w for w, _, _ in parts))
        return _BUILT.setdefault(name, m)
    if name.startswith(POWER_PREFIX):
        vehicle = name[len(POWER_PREFIX) :].strip().removesuffix(".yaml")
        if not vehicle:
            raise FuelModelError(f"{name!r}: name the vehicle, e.g. power:2022 Tesla Model 3 RWD thrml")

        def rate(v, a, a_min=None, a_max=None, _vehicle=vehicle):  # a clip is VT-Micro's; W
            return energy_rate(v, a, DT, vehicle_params(_vehicle))

        m = FuelModel(
            name, "W", float("nan"), torch_rate=rate, human_mean_rate=POWER_HUMAN_MEAN_W.get(vehicle), vehicle=vehicle
        )
        return _BUILT.setdefault(name, m)
    if (
        "/" in name
        and name.split("/", 1)[0] in ("HBEFA3", "HBEFA4", "PHEMlight", "PHEMlight5")
        and name.split("/", 1)[1]
    ):
        family, cls = name.split("/", 1)
        if family == "PHEMlight5":
            return FuelModel(name, "g", 1.0, name, lambda v, a, a_min=None, a_max=None: phemlight5(cls)(v, a))
        return FuelModel(name, "mg", 1e-3, name)
    raise FuelModelError(
        f"unknown fuel model {name!r} (choose {', '.join(FUEL_MODELS)}, "
        "a SUMO class HBEFA3|HBEFA4|PHEMlight|PHEMlight5/<class>, fastsim:<vehicle> or power:<vehicle>)"
    )


def fuel_rate(name: str, v: torch.Tensor, a: torch.Tensor, a_min: float = A_MIN, a_max: float = A_MAX) -> torch.Tensor:
    """Fuel rate of model ``name`` at (v, a) in its native unit per second (torch models only).
    ``a_min``/``a_max``: VT-Micro's validity clip (the other models take any acceleration)."""
    m = fuel_model(name)
    if m.torch_rate is None:
        raise FuelModelError(
            f"fuel model {name!r} has no torch implementation (SUMO or FASTSim evaluates it; "
            f"torch models: {', '.join(k for k, f in FUEL_MODELS.items() if f.torch_rate)})"
        )
    return m.torch_rate(v, a, a_min, a_max)


def reward_scale_factor(name: str) -> float:
    """How much larger the model's native rate is than VT-Micro's (mL/s), on the training humans:
    the reward's F_fuel = -rate / (fuel_scale * factor) then has VT-Micro's mean on those humans."""
    m = fuel_model(name)
    if m.human_mean_rate is None or m.torch_rate is None:
        raise FuelModelError(
            f"reward.fuel_model: {name!r} cannot drive the reward (choose {', '.join(REWARD_FUEL_MODELS)}, or "
            f"power:<vehicle> for a vehicle whose humans' mean is recorded: {', '.join(sorted(POWER_HUMAN_MEAN_W)) or 'none yet'})"
        )
    return m.human_mean_rate / FUEL_MODELS["vt_micro"].human_mean_rate
