"""Fuel and savings of every model row under several fuel models (``fuel_models=[...]``).

For each model row (human, IDM, EcoFollower, ...) and each fuel model, from the row's own
(speed, acceleration) steps t = 0..L-2 of every event (the steps the main table's fuel uses):

- ``fuel_total_g``: sum over all events of rate(v_t, a_t) x dt, in grams (VT-Micro mL x
  ``PETROL_DENSITY_G_PER_L``; SUMO's mg / 1000);
- ``fuel_per_km_g``: fuel_total_g / distance (trapezoid of the speeds), g/km;
- ``saving_vs_human_pct`` = 100 (1 - F / F_human) and ``per_km_saving_vs_human_pct`` (the same per
  km), both over the ``events_compared``: the events where neither this row nor the human collided
  (a collided episode ends early and would otherwise count as a saving).

A FASTSim vehicle (``fastsim:<vehicle>``, ``eco_torchrl.vehicles``) simulates its powertrain on
the row's speeds (the ramp rule and the energy it counts: ``vehicles/fastsim_energy.py``): its block
has ``energy_total_mj`` and ``energy_per_km_mj`` instead of grams, what the energy stands for
(``amount_total`` in ``amount_unit``: litres of petrol, or kWh from an electric car's battery, and
``amount_per_100km``), the battery's net (``battery_total_mj``), the kinetic energy its car holds at
the events' ends beyond the human's (``end_kinetic_vs_human_mj``: a car that ends slower than the human
has recovered some of it, a saving of the end state; ``saving_vs_human_end_adjusted_pct`` counts
that kinetic energy at what the car recovers of it, ``physics.vehicle_energy.recovery``, as the power
model's objective does) and the trace misses
(``trace_miss_steps``, ``trace_miss_events``: steps where the car could not reach the recorded speed)
and ``failed_events`` (events FASTSim could not simulate: left out of that vehicle's comparisons).

VT-Micro is clipped to ``env.fuel_a_min/max`` (its validity range); the SUMO models take the raw
acceleration.  Torch models (``physics.fuel_models``: vt_micro, phemlight5) are computed in torch;
HBEFA3, HBEFA4, PHEMlight and any other SUMO class by SUMO's ``emissionsDrivingCycle``
(``eco_torchrl.sumo.emissions``), one run per class over the steps of all rows.

``human_mean_rates`` and ``grid_check`` are what ``python -m eco_torchrl.fuel_report`` measures (``apps/fuel.py``).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..params import EnvConfig
from ..physics.fuel_models import (
    FASTSIM_PREFIX,
    POWER_PREFIX,
    FuelModelError,
    fuel_model,
    fuel_rate,
    reward_scale_factor,
    sumo_home,
)
from ..physics.metrics import event_distance, step_masks
from ..physics.vehicle_energy import recovery, store_power, vehicle_params
from ..sumo import have_sumo
from ..sumo.emissions import fuel_rates, fuel_rates_many
from ..vehicles import FastsimError, fastsim_energy, have_fastsim

SUMO_DEFAULTS = ["hbefa3", "hbefa4", "phemlight", "phemlight5"]
LABELS = {
    "vt_micro": "VT-Micro",
    "hbefa3": "HBEFA3 PC_G_EU4",
    "hbefa4": "HBEFA4 PC_petrol_Euro-4",
    "phemlight": "PHEMlight PC_G_EU4",
    "phemlight5": "PHEMlight5 PC_EU4_G",
}


def default_fuel_models() -> list[str]:
    """``vt_micro``, plus SUMO's four passenger-car models when SUMO is installed."""
    return ["vt_micro"] + (SUMO_DEFAULTS if have_sumo() else [])


def resolve_fuel_models(names) -> list[str]:
    """The configured list (None: the default), checked: an unknown name, or a model that needs a
    missing SUMO, raises FuelModelError with the reason."""
    names = default_fuel_models() if names is None else [str(n) for n in names]
    if not names:
        raise FuelModelError("empty list (give at least one model, e.g. [vt_micro])")
    if len(set(names)) != len(names):
        raise FuelModelError(f"duplicate names in {names}")
    for n in names:
        m = fuel_model(n)
        if m.is_energy:
            if not have_fastsim():
                raise FuelModelError(f"{n} needs FASTSim: pip install -e '.[fastsim]'")
            try:
                fastsim_energy.vehicle_file(m.fastsim or m.vehicle)
            except FastsimError as e:
                raise FuelModelError(f"{n}: {e}") from None
            continue
        missing = (not have_sumo()) if m.torch_rate is None else (n != "vt_micro" and sumo_home() is None)
        if missing:
            raise FuelModelError(f"{n} needs SUMO: pip install -e '.[sumo]' (or set SUMO_HOME)")
    return names


def label(name: str) -> str:
    """A model's column title."""
    m = fuel_model(name)
    if m.is_energy and have_fastsim():
        try:
            veh = fastsim_energy.vehicle_info(m.fastsim or m.vehicle)["label"]
            return f"FASTSim {veh}" if m.fastsim else f"power model, {veh}"
        except FastsimError:
            pass
    return LABELS.get(name, name)


def config_error(fuel_models, reward_fuel_model: str = "vt_micro") -> str | None:
    """``<key>: <why>`` for a bad ``fuel_models`` list or ``reward.fuel_model`` (one that needs a missing
    SUMO or its data), else None."""
    try:
        resolve_fuel_models(fuel_models)
    except FuelModelError as e:
        return f"fuel_models: {e}"
    name = str(reward_fuel_model)
    try:
        reward_scale_factor(name)
        fuel_rate(name, torch.tensor([10.0]), torch.tensor([0.0]))  # loads its data (SUMO's files)
    except (FuelModelError, FileNotFoundError, FastsimError) as e:
        return f"reward.fuel_model: {str(e).removeprefix('reward.fuel_model: ')}"
    return None


def _steps(traj, dt: float):
    """Flat (v_t, a_t) over the steps t = 0..L-2, the step mask, per-event distance (m), collided."""
    v, acc, gap = traj["v"].double(), traj["accel"].double(), traj["gap"].double()
    state_m, step_m, _ = step_masks(traj["length"], v.shape[1])
    collided = ((gap < 0) & state_m).any(dim=1)
    return v, acc, step_m, event_distance(v, traj["length"], dt), collided


def per_event_fuel_g(trajs: dict[str, dict], names: list[str], env_cfg, progress: bool = True) -> tuple[dict, dict]:
    """{row: {model: per-event fuel [N] in grams}} and {row: (distance_m [N], collided [N])}, for the
    models with grams (FASTSim's vehicles are ``per_event_fastsim``'s)."""
    dt = float(env_cfg.dt)
    steps = {row: _steps(t, dt) for row, t in trajs.items()}
    out = {row: {} for row in trajs}
    names = [n for n in names if not fuel_model(n).is_energy]
    for name in names:
        m = fuel_model(name)
        if m.torch_rate is not None:
            for row, (v, acc, step_m, _, _) in steps.items():
                r = m.torch_rate(v, acc, float(env_cfg.fuel_a_min), float(env_cfg.fuel_a_max)).double()
                out[row][name] = r.masked_fill(~step_m, 0.0).sum(1) * dt * m.grams
    sumo_only = [n for n in names if fuel_model(n).torch_rate is None]
    if sumo_only:  # SUMO: the steps of every row in one timeline, one run per class
        flat_v = torch.cat([v[s] for v, _, s, _, _ in steps.values()]).numpy()
        flat_a = torch.cat([a[s] for _, a, s, _, _ in steps.values()]).numpy()
        rates = fuel_rates_many(flat_v, flat_a, [fuel_model(n).sumo_class for n in sumo_only], progress=progress)
        for name in sumo_only:
            m = fuel_model(name)
            r_all, i = torch.from_numpy(rates[m.sumo_class]), 0
            for row, (v, _, step_m, _, _) in steps.items():
                k = int(step_m.sum())
                full = torch.zeros_like(v)
                full[step_m] = r_all[i : i + k]
                i += k
                out[row][name] = full.sum(1) * dt * m.grams
    return out, {row: (s[3], s[4]) for row, s in steps.items()}


def per_event_fastsim(trajs: dict[str, dict], name: str, env_cfg, progress: bool = True) -> dict[str, dict]:
    """{row: {energy_mj, fuel_mj, battery_mj, miss_steps: [N]}} of FASTSim vehicle model ``name`` on each
    event's speeds v_0..v_{L-1} (the energy of the steps t = 0..L-2, as the other models count)."""
    vehicle, dt = fuel_model(name).fastsim, float(env_cfg.dt)
    out = {}
    for row, t in trajs.items():
        v, length = t["v"].double(), t["length"]
        speeds = [v[i, : int(length[i])].numpy() for i in range(v.shape[0])]
        if progress:
            print(f"[eco_torchrl] FASTSim {vehicle}: row {row} ({len(speeds)} events)", flush=True)
        out[row] = {k: torch.from_numpy(x) for k, x in fastsim_energy.energies(vehicle, speeds, dt, progress).items()}
    return out


def per_event_power(trajs: dict[str, dict], name: str, env_cfg) -> dict[str, dict]:
    """{row: {energy_mj, fuel_mj, battery_mj, miss_steps, failed: [N]}} of the torch power model ``name``
    (``power:<vehicle>``) over each event's steps t = 0..L-2, from the row's speeds v_t -> v_{t+1}."""
    p, dt = vehicle_params(fuel_model(name).vehicle), float(env_cfg.dt)
    out = {}
    for row, t in trajs.items():
        v = t["v"].double()
        _, step_m, _ = step_masks(t["length"], v.shape[1])
        pw = store_power(v[:, :-1], v[:, 1:], dt, p)
        m = step_m[:, :-1]
        e = {
            k: (pw[key] * m).sum(1) * dt / 1e6
            for k, key in (("energy_mj", "energy"), ("fuel_mj", "fuel"), ("battery_mj", "battery"))
        }
        out[row] = e | {"miss_steps": torch.zeros(v.shape[0]), "failed": torch.zeros(v.shape[0])}
    return out


def per_event_energy(traj: dict, names: list[str], env_cfg, progress: bool = False) -> dict[str, dict]:
    """One trajectory set (``traj``: v, accel, gap, length [N, T]) under each model of ``names``, per event:
    {model: {amount [N], km [N], ok [N], unit}}. ``amount`` is the fuel (g) of the steps t = 0..L-2, or,
    under a FASTSim vehicle or a power model, the energy (MJ) net of the kinetic energy the car gained over
    the event valued at what it recovers of it (E - recovery x (KE_end - KE_start), the power model's
    potential term): an electric car that ends slower than it began has recovered energy that its start
    state, not its driving, held. ``ok``: the events the model could simulate (FASTSim's failures: False).
    The generalization report's energy columns (``stress/generalization.py``)."""
    trajs = {"x": traj}
    fuel, dist = per_event_fuel_g(trajs, names, env_cfg, progress)
    km = dist["x"][0] / 1000
    out = {}
    for name in names:
        m = fuel_model(name)
        if m.is_energy:
            e = (
                per_event_fastsim(trajs, name, env_cfg, progress)
                if m.fastsim is not None
                else per_event_power(trajs, name, env_cfg)
            )["x"]
            p = vehicle_params(m.fastsim or m.vehicle)
            dke = _kinetic_mj(p, _end_speed(traj)) - _kinetic_mj(p, traj["v"][:, 0].double())
            amount, ok, unit = e["energy_mj"] - recovery(p) * dke, e["failed"] == 0, "MJ"
        else:
            amount, unit = fuel["x"][name], "g"
            ok = torch.ones(amount.shape[0], dtype=torch.bool)
        out[name] = {"amount": amount.double(), "km": km.double(), "ok": ok, "unit": unit}
    return out


def _saving(a: float, b: float) -> float:
    return 100.0 * (1.0 - a / b) if b > 0 else float("nan")


def fuel_model_metrics(
    trajs: dict[str, dict], names: list[str], env_cfg, ref: str = "human", progress: bool = True
) -> dict[str, dict[str, dict]]:
    """{row: {model: {fuel_total_g, fuel_per_km_g, saving_vs_human_pct, per_km_saving_vs_human_pct,
    events_compared}}} (see the module doc). ``trajs`` must hold ``ref``."""
    fuel, dist = per_event_fuel_g(trajs, names, env_cfg, progress)
    energy = {n: per_event_fastsim(trajs, n, env_cfg, progress) for n in names if fuel_model(n).fastsim is not None}
    energy |= {n: per_event_power(trajs, n, env_cfg) for n in names if fuel_model(n).vehicle is not None}
    d_ref, c_ref = dist[ref]
    res = {}
    for row in trajs:
        d, c = dist[row]
        ok = ~(c | c_ref)
        res[row] = {}
        for name in names:
            if name in energy:
                res[row][name] = _energy_metrics(
                    name, energy[name][row], energy[name][ref], d, d_ref, ok, trajs[row], trajs[ref]
                )
                continue
            f, f_ref = fuel[row][name], fuel[ref][name]
            km, km_ref = float(d[ok].sum()) / 1000, float(d_ref[ok].sum()) / 1000
            F, F_ref = float(f[ok].sum()), float(f_ref[ok].sum())
            total_km = float(d.sum()) / 1000
            res[row][name] = {
                "fuel_total_g": float(f.sum()),
                "fuel_per_km_g": float(f.sum()) / total_km if total_km > 0 else float("nan"),
                "saving_vs_human_pct": _saving(F, F_ref),
                "per_km_saving_vs_human_pct": _saving(F / km, F_ref / km_ref)
                if km > 0 and km_ref > 0
                else float("nan"),
                "events_compared": int(ok.sum()),
            }
    return res


def _end_kinetic_mj(name: str, traj: dict, ref: dict) -> torch.Tensor:
    """[N] the kinetic energy the row's car holds at each event's end more than the human's (MJ; the
    vehicle's mass with its wheels' inertia): an electric car or a hybrid that ends slower has recovered
    part of the difference into its battery, a saving that is the end state's, not the driving's."""
    p = vehicle_params(fuel_model(name).fastsim or fuel_model(name).vehicle)
    return _kinetic_mj(p, _end_speed(traj)) - _kinetic_mj(p, _end_speed(ref))


def _end_speed(traj: dict) -> torch.Tensor:
    """[N] each event's last recorded speed (float64)."""
    v = traj["v"].double()
    return v.gather(1, (traj["length"].long() - 1).clamp_min(0)[:, None])[:, 0]


def _kinetic_mj(p, v: torch.Tensor) -> torch.Tensor:
    """The kinetic energy (MJ) of vehicle ``p`` at speeds ``v``: its mass with its wheels' inertia."""
    return 0.5 * (p.mass_kg + p.wheel_mass_kg) * v.square() / 1e6


def _energy_metrics(name: str, e: dict, e_ref: dict, d, d_ref, ok, traj: dict, ref: dict) -> dict:
    """One row's block under a FASTSim vehicle or a power model (the module doc)."""
    ok = ok & (e["failed"] == 0) & (e_ref["failed"] == 0)  # an event FASTSim could not simulate is left out
    sim = e["failed"] == 0
    km, km_ref, total_km = float(d[ok].sum()) / 1000, float(d_ref[ok].sum()) / 1000, float(d[sim].sum()) / 1000
    E, E_ref = float(e["energy_mj"][ok].sum()), float(e_ref["energy_mj"][ok].sum())
    total = float(e["energy_mj"][sim].sum())
    m = fuel_model(name)
    amount, unit = fastsim_energy.amount(m.fastsim or m.vehicle, total)
    params = vehicle_params(m.fastsim or m.vehicle)
    dke = _end_kinetic_mj(name, traj, ref)
    return {
        "energy_total_mj": total,
        "energy_per_km_mj": total / total_km if total_km > 0 else float("nan"),
        "amount_total": amount,
        "amount_unit": unit,
        "amount_per_100km": 100 * amount / total_km if total_km > 0 else float("nan"),
        "battery_total_mj": float(e["battery_mj"][sim].sum()),
        "saving_vs_human_pct": _saving(E, E_ref),
        "per_km_saving_vs_human_pct": _saving(E / km, E_ref / km_ref) if km > 0 and km_ref > 0 else float("nan"),
        "events_compared": int(ok.sum()),
        "trace_miss_steps": int(e["miss_steps"].sum()),
        "trace_miss_events": int((e["miss_steps"] > 0).sum()),
        "failed_events": int(e["failed"].sum()),
        "end_kinetic_vs_human_mj": float(dke[ok].sum()),
        "saving_vs_human_end_adjusted_pct": _saving(E - recovery(params) * float(dke[ok].sum()), E_ref),
    }


def add_fuel_models(result: dict, trajs: dict[str, dict], names: list[str], env_cfg) -> dict:
    """Put ``fuel_model_metrics`` into ``result["models"][row]["fuel_models"]`` (metrics.json)."""
    fm = fuel_model_metrics(trajs, names, env_cfg)
    for row, d in fm.items():
        result["models"][row]["fuel_models"] = d
    result["fuel_models"] = names
    return result


def _f(x, nd):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def markdown_fuel_tables(result: dict) -> str:
    """Two tables: the saving vs human under each fuel model (per km in brackets), and g/km."""
    names = result.get("fuel_models")
    if not names:
        return ""
    rows = {r: m["fuel_models"] for r, m in result["models"].items() if "fuel_models" in m}
    head = "| model | " + " | ".join(label(n) for n in names) + " |"
    sep = "|" + "---|" * (len(names) + 1)
    lines = [
        "",
        "Fuel saving vs human under each fuel model (total fuel; per km in brackets), over the events "
        "where neither the model nor the human collided:",
        "",
        head,
        sep,
    ]
    for r, d in rows.items():
        lines.append(
            f"| {r} | "
            + " | ".join(
                f"{_f(d[n]['saving_vs_human_pct'], 2)} % ({_f(d[n]['per_km_saving_vs_human_pct'], 2)})" for n in names
            )
            + " |"
        )
    energy_note = (
        " (a real vehicle's model: energy per km in MJ/km and what it stands for, litres of petrol or battery kWh "
        "per 100 km)"
        if any(fuel_model(n).is_energy for n in names)
        else ""
    )
    lines += ["", f"Fuel per km (g/km) and total fuel (kg) under each fuel model{energy_note}:", "", head, sep]
    for r, d in rows.items():
        lines.append(f"| {r} | " + " | ".join(_amount_cell(d[n]) for n in names) + " |")
    keys = ("trace_miss_steps", "trace_miss_events", "failed_events")
    misses = {
        label(n): [sum(d[n].get(k, 0) for d in rows.values()) for k in keys]
        for n in names
        if fuel_model(n).fastsim is not None
    }
    if misses:
        lines += [
            "",
            "FASTSim trace misses (steps where the car fell short of the row's speed by more than "
            f"{fastsim_energy.MISS_TOL} m/s) and events it could not simulate (left out of that vehicle's "
            "comparisons), all rows: "
            + "; ".join(f"{k} {s} steps in {e} events, {f} failed" for k, (s, e, f) in misses.items()),
        ]
    return "\n".join(lines) + "\n"


def _amount_cell(m: dict) -> str:
    if "energy_per_km_mj" in m:
        return f"{_f(m['energy_per_km_mj'], 3)} MJ/km, {_f(m['amount_per_100km'], 2)} {m['amount_unit']}/100 km"
    return f"{_f(m['fuel_per_km_g'], 1)} g/km, {_f(m['fuel_total_g'] / 1000, 3)} kg"


# ---------------------------------------------------------------- the fuel tool's measurements
def human_mean_rates(es, names, dt: float = 0.1, fuel_a_min: float = -1.5, fuel_a_max: float = 3.0) -> dict[str, float]:
    """Mean fuel rate (native unit/s) of the recorded humans over the steps t = 0..L-2 of ``es``."""
    _, step_m, _ = step_masks(es.length, es.td["v"].shape[1])
    v, a = es.td["v"].double()[step_m], es.human_accel(dt).double()[step_m]
    return {n: float(fuel_model(n).torch_rate(v, a, fuel_a_min, fuel_a_max).mean()) for n in names}


def grid_check(models=("phemlight5",)) -> float:
    """Largest relative difference torch vs SUMO on a (v, a) grid (v 0..36 m/s, a -3..3 m/s^2)."""
    v = torch.cat([torch.tensor([0.0, 0.2, 0.5, 0.6, 1.0, 2.0, 2.7, 2.8, 3.0]), torch.arange(4.0, 36.0, 1.5)]).double()
    a = torch.arange(-3.0, 3.01, 0.25).double()
    V, A = (x.reshape(-1) for x in torch.meshgrid(v, a, indexing="ij"))
    worst = 0.0
    for n in models:
        m = fuel_model(n)
        mine = m.torch_rate(V, A) * m.grams * 1000.0  # mg/s
        ref = torch.from_numpy(fuel_rates(V.numpy(), A.numpy(), m.sumo_class))
        err = ((mine - ref).abs() / ref.abs().clamp_min(1e-9)).masked_fill((mine - ref).abs() < 1e-6, 0.0)
        worst = max(worst, float(err.max()))
        print(
            f"{n} ({m.sumo_class}): {V.numel()} grid points, {int((ref == 0).sum())} with zero fuel (coasting), "
            f"max relative difference torch vs SUMO {float(err.max()):.2e}"
        )
    return worst


def power_model_errors(es, vehicles, env_cfg=None, progress: bool = False) -> dict[str, dict]:
    """The torch power model (``power:<vehicle>``) against FASTSim itself on the recorded humans of
    ``es``, per vehicle: {total_pct (torch / FASTSim - 1 over all events, in %), median_pct, p5_pct,
    p95_pct (per event), events (both simulated), fastsim_mj, torch_mj}. ``env_cfg``: its dt (default
    the env's default)."""
    env_cfg = EnvConfig() if env_cfg is None else env_cfg
    humans = {"human": {"v": es.td["v"], "length": es.length}}
    out = {}
    for veh in vehicles:
        ref = {
            k: x.numpy()
            for k, x in per_event_fastsim(humans, f"{FASTSIM_PREFIX}{veh}", env_cfg, progress)["human"].items()
        }
        mine = per_event_power(humans, f"{POWER_PREFIX}{veh}", env_cfg)["human"]["energy_mj"].numpy()
        ok = ref["failed"] == 0
        e_ref, e_m = ref["energy_mj"][ok], mine[ok]
        per = 100 * (e_m - e_ref) / np.abs(e_ref)
        out[veh] = {
            "total_pct": float(100 * (e_m.sum() / e_ref.sum() - 1)),
            "median_pct": float(np.median(per)),
            "p5_pct": float(np.percentile(per, 5)),
            "p95_pct": float(np.percentile(per, 95)),
            "events": int(ok.sum()),
            "fastsim_mj": float(e_ref.sum()),
            "torch_mj": float(e_m.sum()),
        }
    return out
