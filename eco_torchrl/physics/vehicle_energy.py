"""A batched power-based energy model of a real vehicle, as pure tensor functions.

For a step from speed ``v`` to ``v_next`` over ``dt`` (elementwise, any batch shape), the power the
vehicle draws from its stores (W):

    P_wheel = (m + m_w) (v_next^2 - v^2) / (2 dt)                  inertia (m_w: the wheels' rotating mass)
            + m g c_rr v_avg + 1/2 rho C_d A v_avg^3              rolling and aerodynamic load (grade 0)
    P_in    = P_wheel / eta_tr if P_wheel >= 0 else P_wheel eta_tr  through the transmission

- **electric** (``bev``): the motor gives P_in at eta_em(P_in / P_em_max) (or takes it back while
  braking, down to the charge limit ``min(P_em_max, P_res_max)``: beyond it the friction brakes work);
  the map is read at the *signed* power fraction, as FASTSim 3.1 reads it, so regeneration runs at
  the map's first point (FASTSim's own results: mechanical / electrical power = eta_em(0) while braking);
  the auxiliaries add ``P_aux``, and the battery gives the sum at eta_res (or stores it at eta_res);
- **conventional** (``conv``): the engine gives max(P_in, 0) + P_aux at eta_fc(P / P_fc_max); its
  fuel power is that over the efficiency (a braking car still feeds its auxiliaries);
- **hybrid** (``hev``): the engine's positive work at its peak efficiency (a hybrid's controller keeps
  the engine near it, the motor covers the rest) and regenerative braking through motor and battery,
  what it recovers worth ``charge_factor`` joules of fuel each (the rule of
  ``vehicles/fastsim_energy.py``): a hybrid-like vehicle, not its controller.

Every parameter is read from a FASTSim vehicle file (``from_fastsim_dict``: mass, drag, rolling
resistance, wheel inertia, transmission, motor and engine efficiency maps, battery efficiency and
power, auxiliary load), never retyped; ``eco_torchrl.vehicles`` loads the file. Its error against
FASTSim itself on the test events is measured by ``python -m eco_torchrl.fuel_report energy`` and
held by ``tests/test_vehicle_energy.py`` (docs/energy.md).
"""

from __future__ import annotations

import functools
import importlib.util
import warnings
from dataclasses import dataclass

import torch

from ..params import EcoError


class FastsimError(EcoError, RuntimeError):
    """FASTSim is missing, a vehicle is unknown, or a simulation failed; the message says which."""


def have_fastsim() -> bool:
    """NREL FASTSim's Python package is installed (``pip install -e '.[fastsim]'``)."""
    try:
        return importlib.util.find_spec("fastsim") is not None
    except (ImportError, ValueError):
        return False


def _fastsim():
    if not have_fastsim():
        raise FastsimError("FASTSim is not installed: pip install -e '.[fastsim]'")
    import fastsim  # optional: the [fastsim] extra (its vehicle files)

    return fastsim


@functools.lru_cache(maxsize=1)
def vehicle_files() -> tuple[str, ...]:
    """The vehicle files FASTSim ships, as it lists them (e.g. ``2012_Ford_Fusion.yaml``)."""
    return tuple(sorted(str(p) for p in _fastsim().Vehicle.list_resources()))


def vehicle_file(name: str) -> str:
    """The vehicle file of ``name`` (its file name, with or without ``.yaml``), or FastsimError
    listing the choices."""
    files = vehicle_files()
    for f in files:
        if name in (f, f.removesuffix(".yaml")):
            return f
    choices = ", ".join(f"'{f.removesuffix('.yaml')}'" for f in files)
    raise FastsimError(f"unknown FASTSim vehicle {name!r} (choose {choices})")


def vehicle_dict(name: str) -> dict:
    """A FASTSim vehicle file's contents (``fastsim.Vehicle.to_dict()``)."""
    fsim = _fastsim()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return fsim.Vehicle.from_resource(vehicle_file(name)).to_dict()


@functools.lru_cache(maxsize=None)
def vehicle_params(name: str) -> "VehicleEnergyParams":
    """The energy parameters of FASTSim vehicle ``name``, read from its file (cached)."""
    return from_fastsim_dict(vehicle_file(name).removesuffix(".yaml"), vehicle_dict(name))


GRAVITY = 9.81  # m/s^2 (FASTSim's)
AIR_DENSITY = 1.2  # kg/m^3 (FASTSim's constant air density)
RES_TEMP_C = 23.0  # a battery efficiency map over C-rate and temperature is read at this temperature


@dataclass(frozen=True)
class VehicleEnergyParams:
    """One vehicle's energy parameters (SI units; efficiency maps as (power fractions, efficiencies),
    interpolated linearly, or by the lower point where ``*_step``)."""

    name: str
    kind: str  # conv | hev | bev
    mass_kg: float
    wheel_mass_kg: float  # the wheels' rotating inertia as a mass: n I / r^2
    drag_area_m2: float  # C_d A
    rr_coef: float
    trans_eff: float
    aux_w: float
    fc_max_w: float = 0.0
    fc_eff: tuple = ()
    fc_eff_x: tuple = ()
    em_max_w: float = 0.0
    em_eff: tuple = ()
    em_eff_x: tuple = ()
    em_step: bool = False
    res_eff: float = 1.0  # the battery's one-way efficiency, or its map over the C-rate (below)
    res_eff_c: tuple = ()  # C-rates of the map (1/h: power / capacity in Wh), at RES_TEMP_C
    res_eff_map: tuple = ()
    res_capacity_j: float = 0.0
    res_max_w: float = float("inf")
    charge_factor: float = 1.0  # hybrid: fuel joules per battery joule


@functools.lru_cache(maxsize=256)
def _table(values: tuple, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """A map's points as a tensor, made once per dtype and device (the env's step calls the model)."""
    return torch.tensor(values, dtype=dtype, device=device)


def _interp(x: torch.Tensor, xp: tuple, fp: tuple, step: bool = False) -> torch.Tensor:
    """Piecewise-linear (or step: the lower point's value) interpolation, constant beyond the ends."""
    xp_t, fp_t = _table(xp, x.dtype, x.device), _table(fp, x.dtype, x.device)
    xc = x.clamp(float(xp[0]), float(xp[-1]))
    i = (torch.searchsorted(xp_t, xc.contiguous(), right=True) - 1).clamp(0, len(xp) - 2)
    x0, x1, f0, f1 = xp_t[i], xp_t[i + 1], fp_t[i], fp_t[i + 1]
    if step:
        return torch.where(xc >= x1, f1, f0)
    return f0 + (f1 - f0) * (xc - x0) / (x1 - x0)


def _res_eff(elec: torch.Tensor, p: VehicleEnergyParams):
    """The battery's efficiency at the electrical power ``elec`` (W, signed): constant, or its map over
    the C-rate (``elec / capacity in Wh``)."""
    if not p.res_eff_c:
        return p.res_eff
    return _interp(elec / (p.res_capacity_j / 3600.0), p.res_eff_c, p.res_eff_map)


def wheel_power(v: torch.Tensor, v_next: torch.Tensor, dt: float, p: VehicleEnergyParams) -> torch.Tensor:
    """Power at the wheels (W) over the step v -> v_next: inertia, rolling and aerodynamic load."""
    v_avg = 0.5 * (v + v_next)
    inertia = (p.mass_kg + p.wheel_mass_kg) * (v_next.square() - v.square()) / (2.0 * dt)
    road = p.mass_kg * GRAVITY * p.rr_coef * v_avg + 0.5 * AIR_DENSITY * p.drag_area_m2 * v_avg.pow(3)
    return inertia + road


def store_power(v: torch.Tensor, v_next: torch.Tensor, dt: float, p: VehicleEnergyParams) -> dict[str, torch.Tensor]:
    """{"energy", "fuel", "battery"}: the power (W) drawn over the step v -> v_next from all stores (a
    hybrid's fuel equivalent), from the fuel and from the battery (net; negative while charging)."""
    pw = wheel_power(v, v_next, dt, p)
    p_in = torch.where(pw >= 0, pw / p.trans_eff, pw * p.trans_eff)
    zero = torch.zeros_like(p_in)
    if p.kind == "conv":
        out = p_in.clamp_min(0.0) + p.aux_w
        fuel = out / _interp(out / p.fc_max_w, p.fc_eff_x, p.fc_eff)
        return {"energy": fuel, "fuel": fuel, "battery": zero}
    limit = min(p.em_max_w, p.res_max_w)
    regen = p_in.clamp(-limit, 0.0)  # the friction brakes take what is beyond the charge limit
    if p.kind == "bev":
        drive = p_in.clamp_min(0.0)
        eta = _interp(p_in / p.em_max_w, p.em_eff_x, p.em_eff, p.em_step)  # signed: regen at the map's first point
        elec = drive / eta + regen * eta + p.aux_w
        eta_res = _res_eff(elec, p)
        batt = torch.where(elec >= 0, elec / eta_res, elec * eta_res)
        return {"energy": batt, "fuel": zero, "battery": batt}
    if p.kind == "hev":
        eta_em = _interp(regen / p.em_max_w, p.em_eff_x, p.em_eff, p.em_step)
        fuel = (p_in.clamp_min(0.0) + p.aux_w) / max(p.fc_eff)
        batt = regen * eta_em
        batt = batt * _res_eff(batt, p)
        return {"energy": fuel + p.charge_factor * batt, "fuel": fuel, "battery": batt}
    raise ValueError(f"unknown powertrain kind {p.kind!r} (conv | hev | bev)")


@functools.lru_cache(maxsize=None)
def recovery(p: VehicleEnergyParams) -> float:
    """What a joule of the car's kinetic energy is worth in its stores' energy: what regenerative
    braking returns of it (transmission x the motor's braking efficiency x the battery's; a hybrid's
    in fuel, x its charge factor); 0 for a conventional car, which brakes it away."""
    if p.kind == "conv":
        return 0.0
    res = p.res_eff if not p.res_eff_c else float(_interp(torch.tensor([0.0]), p.res_eff_c, p.res_eff_map)[0])
    eta = p.trans_eff * float(p.em_eff[0]) * res
    return eta * (p.charge_factor if p.kind == "hev" else 1.0)


def energy_rate(v: torch.Tensor, a: torch.Tensor, dt: float, p: VehicleEnergyParams) -> torch.Tensor:
    """The rate (W) at which a step at speed ``v`` with acceleration ``a`` (the next speed
    ``max(v + a dt, 0)``) spends the car's stored energy, its kinetic energy counted at what it can
    recover of it (``recovery``): ``store_power - recovery x dKE/dt``. The reward's and the solvers'
    form of the model: braking that recovers what it can costs nothing, a speed given up at an
    episode's end is not a saving (a potential-based term: over a step it only moves energy between
    the battery and the motion), and the energy lost on the way (road load, drivetrain, friction
    brakes, auxiliaries) is what remains. Tables count ``store_power`` itself."""
    v_next = (v + a * dt).clamp_min(0.0)
    dke = (p.mass_kg + p.wheel_mass_kg) * (v_next.square() - v.square()) / (2.0 * dt)
    return store_power(v, v_next, dt, p)["energy"] - recovery(p) * dke


def _curve(interp: dict) -> tuple[tuple, tuple, bool]:
    data = interp["data"]
    strategy = interp.get("strategy")
    step = isinstance(strategy, dict) and "Step" in strategy or strategy == "Step"
    return tuple(float(x) for x in data["grid"][0]["data"]), tuple(float(x) for x in data["values"]["data"]), step


def _const(eff) -> float:
    if isinstance(eff, dict):
        if "Constant" in eff:
            return float(eff["Constant"])
        raise ValueError(f"a non-constant efficiency map is not supported here: {list(eff)}")
    return float(eff)


def from_fastsim_dict(name: str, d: dict) -> VehicleEnergyParams:
    """The parameters of a FASTSim vehicle from its file's contents (``fastsim.Vehicle.to_dict()``)."""
    pt_name, pt = next(iter(d["pt_type"].items()))
    kind = {"Conv": "conv", "HEV": "hev", "BEV": "bev"}.get(pt_name)
    if kind is None:
        raise ValueError(f"{name}: powertrain {pt_name} is not modelled (Conv, HEV, BEV)")
    ch = d["chassis"]
    common = dict(
        name=name,
        kind=kind,
        mass_kg=float(d["mass_kilograms"]),
        wheel_mass_kg=float(ch["wheel_inertia_kilogram_square_meters"])
        * int(ch["num_wheels"])
        / float(ch["wheel_radius_meters"]) ** 2,
        drag_area_m2=float(ch["drag_coef"]) * float(ch["frontal_area_square_meters"]),
        rr_coef=float(ch["wheel_rr_coef"]),
        trans_eff=_const(pt["transmission"]["eff_interp"]),
        aux_w=float(d.get("pwr_aux_base_watts") or 0.0),
    )
    extra = {}
    if "fc" in pt:
        x, y, _ = _curve(pt["fc"]["eff_interp_from_pwr_out"])
        extra.update(fc_max_w=float(pt["fc"]["pwr_out_max_watts"]), fc_eff_x=x, fc_eff=y)
    if "em" in pt:
        x, y, step = _curve(pt["em"]["eff_interp_achieved"])
        extra.update(em_max_w=float(pt["em"]["pwr_out_max_watts"]), em_eff_x=x, em_eff=y, em_step=step)
    if "res" in pt:
        res, eff = pt["res"], pt["res"]["eff_interp"]
        extra.update(res_max_w=float(res["pwr_out_max_watts"]), res_capacity_j=float(res["energy_capacity_joules"]))
        if isinstance(eff, dict) and "CRateTemperature" in eff:
            data = eff["CRateTemperature"]["data"]
            c, temps = data["grid"][0]["data"], data["grid"][1]["data"]
            j = min(range(len(temps)), key=lambda t: abs(float(temps[t]) - RES_TEMP_C))
            vals = data["values"]["data"]  # row-major [C-rate, temperature]
            extra.update(
                res_eff_c=tuple(float(x) for x in c),
                res_eff_map=tuple(float(vals[i * len(temps) + j]) for i in range(len(c))),
            )
        else:
            extra["res_eff"] = _const(eff)
    if kind == "hev":
        extra["charge_factor"] = 1.0 / (max(extra["fc_eff"]) * max(extra["em_eff"]))
    return VehicleEnergyParams(**common, **extra)
