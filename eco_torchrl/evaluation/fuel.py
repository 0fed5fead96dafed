"""Fuel and savings of every model row under several fuel models (``fuel_models=[...]``).

For each model row (human, IDM, EcoFollower, ...) and each fuel model, from the row's own
(speed, acceleration) steps t = 0..L-2 of every event (the steps the main table's fuel uses):

- ``fuel_total_g``: sum over all events of rate(v_t, a_t) x dt, in grams (VT-Micro mL x
  ``PETROL_DENSITY_G_PER_L``; SUMO's mg / 1000);
- ``fuel_per_km_g``: fuel_total_g / distance (trapezoid of the speeds), g/km;
- ``saving_vs_human_pct`` = 100 (1 - F / F_human) and ``per_km_saving_vs_human_pct`` (the same per
  km), both over the ``events_compared``: the events where neither this row nor the human collided
  (a collided episode ends early and would otherwise count as a saving).

VT-Micro is clipped to ``env.fuel_a_min/max`` (its validity range); the SUMO models take the raw
acceleration.  Torch models (``physics.fuel_models``: vt_micro, phemlight5) are computed in torch;
HBEFA3, HBEFA4, PHEMlight and any other SUMO class by SUMO's ``emissionsDrivingCycle``
(``eco_torchrl.sumo.emissions``), one run per class over the steps of all rows.

``human_mean_rates`` and ``grid_check`` are what ``python -m eco_torchrl.fuel_report`` measures (``apps/fuel.py``).
"""

from __future__ import annotations

import math

import torch

from ..physics.fuel_models import (
    FuelModelError,
    fuel_model,
    fuel_rate,
    reward_scale_factor,
    sumo_home,
)
from ..physics.metrics import event_distance, step_masks
from ..sumo import have_sumo
from ..sumo.emissions import fuel_rates, fuel_rates_many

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
        missing = (not have_sumo()) if m.torch_rate is None else (n != "vt_micro" and sumo_home() is None)
        if missing:
            raise FuelModelError(f"{n} needs SUMO: pip install -e '.[sumo]' (or set SUMO_HOME)")
    return names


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
    except (FuelModelError, FileNotFoundError) as e:
        return f"reward.fuel_model: {str(e).removeprefix('reward.fuel_model: ')}"
    return None


def _steps(traj, dt: float):
    """Flat (v_t, a_t) over the steps t = 0..L-2, the step mask, per-event distance (m), collided."""
    v, acc, gap = traj["v"].double(), traj["accel"].double(), traj["gap"].double()
    state_m, step_m, _ = step_masks(traj["length"], v.shape[1])
    collided = ((gap < 0) & state_m).any(dim=1)
    return v, acc, step_m, event_distance(v, traj["length"], dt), collided


def per_event_fuel_g(trajs: dict[str, dict], names: list[str], env_cfg, progress: bool = True) -> tuple[dict, dict]:
    """{row: {model: per-event fuel [N] in grams}} and {row: (distance_m [N], collided [N])}."""
    dt = float(env_cfg.dt)
    steps = {row: _steps(t, dt) for row, t in trajs.items()}
    out = {row: {} for row in trajs}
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


def _saving(a: float, b: float) -> float:
    return 100.0 * (1.0 - a / b) if b > 0 else float("nan")


def fuel_model_metrics(
    trajs: dict[str, dict], names: list[str], env_cfg, ref: str = "human", progress: bool = True
) -> dict[str, dict[str, dict]]:
    """{row: {model: {fuel_total_g, fuel_per_km_g, saving_vs_human_pct, per_km_saving_vs_human_pct,
    events_compared}}} (see the module doc). ``trajs`` must hold ``ref``."""
    fuel, dist = per_event_fuel_g(trajs, names, env_cfg, progress)
    d_ref, c_ref = dist[ref]
    res = {}
    for row in trajs:
        d, c = dist[row]
        ok = ~(c | c_ref)
        res[row] = {}
        for name in names:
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
    head = "| model | " + " | ".join(LABELS.get(n, n) for n in names) + " |"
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
    lines += ["", "Fuel per km (g/km) and total fuel (kg) under each fuel model:", "", head, sep]
    for r, d in rows.items():
        lines.append(
            f"| {r} | "
            + " | ".join(f"{_f(d[n]['fuel_per_km_g'], 1)} g/km, {_f(d[n]['fuel_total_g'] / 1000, 3)} kg" for n in names)
            + " |"
        )
    return "\n".join(lines) + "\n"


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
