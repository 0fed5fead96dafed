"""Table-1 metrics over padded trajectories, pooled over all valid time steps of all events.

Which steps (an event of L recorded states, t = 0..L-1):
- TTC and time headway: every state t = 0..L-1.
- fuel rate: every step t = 0..L-2, VT-Micro at (v_t, a_t), a_t applied from t to t+1.
- jerk: every step t = 1..L-2, |a_t - a_{t-1}| / dt.
- distance: trapezoid of speeds over t = 0..L-1.
"""

from __future__ import annotations

import torch

from .fuel import vt_micro_fuel_rate
from .indicators import time_headway, ttc


def _median(x: torch.Tensor) -> float:
    return float(torch.quantile(x.double(), 0.5)) if x.numel() else float("nan")


def step_masks(length: torch.Tensor, T: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """[N, T] masks of the valid states (t < L), steps (t < L-1) and jerk steps (1 <= t < L-1)."""
    idx = torch.arange(T, device=length.device)[None, :]
    L = length[:, None]
    return idx < L, idx < L - 1, (idx >= 1) & (idx < L - 1)


def trajectory_metrics(
    v: torch.Tensor,
    gap: torch.Tensor,
    rel: torch.Tensor,
    accel: torch.Tensor,
    length: torch.Tensor,
    dt: float = 0.1,
    fuel_a_min: float | None = None,
    fuel_a_max: float | None = None,
) -> dict[str, float]:
    """Metrics of N trajectories ([N, T] padded tensors, ``length`` [N])."""
    v, gap, rel, accel = (x.double() for x in (v, gap, rel, accel))
    state_m, step_m, jerk_m = step_masks(length, v.shape[1])
    fuel_kw = {}
    if fuel_a_min is not None:
        fuel_kw["a_min"] = fuel_a_min
    if fuel_a_max is not None:
        fuel_kw["a_max"] = fuel_a_max

    g, r, vv = gap[state_m], rel[state_m], v[state_m]
    ttc_s = ttc(g, r)
    ttc_finite = ttc_s[torch.isfinite(ttc_s)]
    ttc_app = ttc_s[(r < 0)]
    h = time_headway(g, vv)
    fuel = vt_micro_fuel_rate(v, accel, **fuel_kw)[step_m]
    jerk_prev = torch.zeros_like(accel)
    jerk_prev[:, 1:] = accel[:, :-1]
    jerk_abs = ((accel - jerk_prev).abs() / dt)[jerk_m]
    dist = (0.5 * dt * (v[:, :-1] + v[:, 1:]))[step_m[:, :-1]].sum()
    fuel_total_ml = fuel.sum() * dt
    collided = ((gap < 0) & state_m).any(dim=1)
    return {
        "n_events": int(length.numel()),
        "n_steps": int(state_m.sum()),
        "ttc_median": abs(_median(ttc_finite)),
        "ttc_signed_median": _median(ttc_finite),
        "ttc_approach_median": _median(ttc_app),
        "ttc_approach_min": float(ttc_app.min()) if ttc_app.numel() else float("inf"),
        "ttc_under_4s_frac": float(((ttc_s >= 0) & (ttc_s < 4)).double().mean()),
        "headway_median": _median(h),
        "headway_mean": float(h.mean()),
        "jerk_median": _median(jerk_abs),
        "jerk_mean": float(jerk_abs.mean()),
        "fuel_median": _median(fuel),
        "fuel_mean": float(fuel.mean()),
        "fuel_total_l": float(fuel_total_ml / 1000.0),
        "distance_km": float(dist / 1000.0),
        "fuel_per_km_ml": float(fuel_total_ml / (dist / 1000.0)) if dist > 0 else float("nan"),
        "gap_min": float(g.min()),
        "collisions": int(collided.sum()),
    }


def compare_to_reference(models: dict[str, dict], ref: str = "human") -> dict[str, dict]:
    """Add savings relative to ``ref`` (same events, same steps): fuel, fuel per km, distance."""
    base = models[ref]
    out = {}
    for name, m in models.items():
        m = dict(m)
        m["fuel_saving_vs_human_pct"] = 100.0 * (1.0 - m["fuel_total_l"] / base["fuel_total_l"])
        m["fuel_per_km_saving_vs_human_pct"] = 100.0 * (1.0 - m["fuel_per_km_ml"] / base["fuel_per_km_ml"])
        m["distance_gap_vs_human_pct"] = 100.0 * (m["distance_km"] / base["distance_km"] - 1.0)
        out[name] = m
    return out
