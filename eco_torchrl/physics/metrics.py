"""Table-1 metrics over padded trajectories, pooled over all valid time steps of all events.

Which steps (an event of L recorded states, t = 0..L-1):
- TTC and time headway: every *moving* state (follower speed >= ``MOVING_SPEED``), so that a
  follower standing still does not give an infinite headway; the approach TTC and the
  TTC-under-4-s share take every state.
- fuel rate: every step t = 0..L-2, VT-Micro at (v_t, a_t), a_t applied from t to t+1.
- jerk: every step t = 1..L-2, |a_t - a_{t-1}| / dt.
- distance: trapezoid of speeds over t = 0..L-1.
- safety-filter counts (when recorded): every step t = 0..L-2.
- stalls: every state (see ``STALL_SPEED``); the distance vs the leader: trapezoid of the leader's
  speeds (v + rel) over t = 0..L-1 against the follower's.
- acceleration: the *realised* one (``physics.realised_accel``: 0 for a car held at the speed
  floor), which is what the env and the simulators record as ``accel``.

Savings against a reference (the human drivers) compare total fuel over the events that
*both* completed without a collision (``events_compared``): a collided episode ends early and
would otherwise count as a saving.  The raw totals over all events keep their own keys.
"""

from __future__ import annotations

import torch

from ..params import SafetyParams
from .fuel import vt_micro_fuel_rate
from .indicators import time_headway, ttc
from .safety import required_gap

MOVING_SPEED = 1.0  # m/s: headway and TTC statistics take the states at or above it

# Stalls: a car that stops in a free lane.  A *stall state* is one at (near) standstill
# (v < STALL_SPEED) while the leader moves (v_lead >= STALL_LEAD_SPEED) and the gap exceeds the
# safety rule's required gap (physics/safety.py, default SafetyParams, at env.a_emergency) by more
# than STALL_MARGIN: nothing forces a stop there.  An event is *stalled* when one stall lasts at
# least STALL_MIN_S.  A stall is never "unavoidable": every one counts against the model.
STALL_SPEED = 0.5  # m/s: (near) standstill
STALL_LEAD_SPEED = 1.0  # m/s: the leader is moving
STALL_MARGIN = 10.0  # m of free road beyond the safe-distance rule's gap
STALL_MIN_S = 5.0  # s: a stall this long makes the event stalled (a driver's start-up delay is 1-2 s)


def quantile(x: torch.Tensor, q: float) -> float:
    """``torch.quantile(x, q)`` (its linear interpolation in ``x``'s dtype, NaN where ``x`` holds one), to the
    last bit, by selection (``torch.kthvalue``) instead of a full sort: 3-4x faster on a batch's steps."""
    x = x.reshape(-1)
    n = x.numel()
    if n == 0 or bool(torch.isnan(x).any()):
        return float("nan")
    rank = torch.tensor(q, dtype=x.dtype) * (n - 1)  # (torch's own arithmetic: q in the input's dtype)
    lo, hi = int(rank), int(torch.ceil(rank))
    a = torch.kthvalue(x, lo + 1).values
    b = a if hi == lo else torch.kthvalue(x, hi + 1).values
    return float(torch.lerp(a, b, rank - lo))


def _median(x: torch.Tensor) -> float:
    return quantile(x.double(), 0.5)


def valid_mask(length: torch.Tensor, T: int) -> torch.Tensor:
    """[N, T] bool: t < length[n], the recorded states of events padded to T steps (the one home
    of this mask; ``valid_mask(length - 1, T)`` is the mask of the steps, i.e. the actions)."""
    return torch.arange(T, device=length.device)[None, :] < length[:, None]


def step_masks(length: torch.Tensor, T: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """[N, T] masks of the valid states (t < L), steps (t < L-1) and jerk steps (1 <= t < L-1)."""
    step = valid_mask(length - 1, T)
    return valid_mask(length, T), step, step & (torch.arange(T, device=length.device) >= 1)[None, :]


def run_lengths(mask: torch.Tensor) -> torch.Tensor:
    """[..., T] long: the length of the run of True values that ends at each step (0 where False)."""
    c = mask.long().cumsum(-1)
    reset = torch.where(mask, torch.zeros_like(c), c).cummax(-1).values
    return c - reset


def stall_states(
    v: torch.Tensor,
    gap: torch.Tensor,
    rel: torch.Tensor,
    a_emergency: float = -8.0,
    dt: float = 0.1,
    gap_update: str = "trapezoid",
    margin: float = STALL_MARGIN,
) -> torch.Tensor:
    """Bool, the shape of ``v``: the stall states (see ``STALL_SPEED`` above): near standstill, the leader
    moving, and more than ``margin`` m of gap beyond the safe-distance rule's."""
    v_lead = v + rel
    need = required_gap(v.clamp_min(0.0), v_lead.clamp_min(0.0), SafetyParams(), a_emergency, dt, gap_update)
    return (v < STALL_SPEED) & (v_lead >= STALL_LEAD_SPEED) & (gap > need + margin)


def event_distance(speed: torch.Tensor, length: torch.Tensor, dt: float = 0.1) -> torch.Tensor:
    """[N] m: the trapezoid of each event's speeds [N, T] over its recorded states (the one home of the
    distance rule: the follower's, the leader's, every fuel model's per km)."""
    step_m = valid_mask(length - 1, speed.shape[-1])[..., :-1]
    return (0.5 * dt * (speed[..., :-1] + speed[..., 1:])).masked_fill(~step_m, 0.0).sum(-1)


def stall_metrics(
    v,
    gap,
    rel,
    length,
    dt: float = 0.1,
    a_emergency: float = -8.0,
    gap_update: str = "trapezoid",
    min_s: float = STALL_MIN_S,
) -> dict:
    """Stalls of N padded trajectories: ``stall_frac`` (share of the recorded states), ``stall_s`` (total
    time, s), ``stall_longest_s`` and ``stalled_events`` (a stall of at least ``min_s``).
    ``_per_event``: ``stalled`` [N] bool."""
    state_m = valid_mask(length, v.shape[-1])
    st = stall_states(v, gap, rel, a_emergency, dt, gap_update) & state_m
    longest = run_lengths(st).amax(-1) if st.numel() else torch.zeros(v.shape[:-1], dtype=torch.long)
    stalled = longest.double() * dt >= min_s - 1e-9
    return {
        "stall_frac": float(st.sum()) / max(1, int(state_m.sum())),
        "stall_s": float(st.sum()) * dt,
        "stall_longest_s": float(longest.max()) * dt if longest.numel() else 0.0,
        "stalled_events": int(stalled.sum()),
        "_per_event": {"stalled": stalled},
    }


def trajectory_metrics(
    v: torch.Tensor,
    gap: torch.Tensor,
    rel: torch.Tensor,
    accel: torch.Tensor,
    length: torch.Tensor,
    dt: float = 0.1,
    fuel_a_min: float | None = None,
    fuel_a_max: float | None = None,
    shield_active: torch.Tensor | None = None,
    emergency_brake: torch.Tensor | None = None,
    moving_speed: float = MOVING_SPEED,
    a_emergency: float = -8.0,
    gap_update: str = "trapezoid",
) -> dict:
    """Metrics of N trajectories ([N, T] padded tensors, ``length`` [N]).

    The private key ``_per_event`` holds per-event totals (fuel mL, distance m, collided) that
    ``compare_to_reference`` needs; ``public`` strips it for output."""
    v, gap, rel, accel = (x.double() for x in (v, gap, rel, accel))
    state_m, step_m, jerk_m = step_masks(length, v.shape[1])
    fuel_kw = {}
    if fuel_a_min is not None:
        fuel_kw["a_min"] = fuel_a_min
    if fuel_a_max is not None:
        fuel_kw["a_max"] = fuel_a_max

    g, r, vv = gap[state_m], rel[state_m], v[state_m]
    moving = vv >= moving_speed
    ttc_s = ttc(g, r)
    ttc_finite = ttc_s[torch.isfinite(ttc_s) & moving]
    ttc_app = ttc_s[(r < 0)]
    h = time_headway(g[moving], vv[moving])
    fuel_full = vt_micro_fuel_rate(v, accel, **fuel_kw).masked_fill_(~step_m, 0.0)
    fuel = fuel_full[step_m]
    jerk_prev = torch.zeros_like(accel)
    jerk_prev[:, 1:] = accel[:, :-1]
    jerk_abs = ((accel - jerk_prev).abs() / dt)[jerk_m]
    dist_ev = event_distance(v, length, dt)
    dist = dist_ev.sum()
    dist_lead = event_distance(v + rel, length, dt).sum()  # the leader's progress
    fuel_ev = fuel_full.sum(1) * dt
    fuel_total_ml = fuel.sum() * dt
    collided = ((gap < 0) & state_m).any(dim=1)
    out = {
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
        "jerk_p95": quantile(jerk_abs, 0.95),
        "accel_min": float(accel[step_m].min()) if bool(step_m.any()) else float("nan"),  # the hardest braking
        "fuel_median": _median(fuel),
        "fuel_mean": float(fuel.mean()),
        "fuel_total_l": float(fuel_total_ml / 1000.0),
        "distance_km": float(dist / 1000.0),
        "fuel_per_km_ml": float(fuel_total_ml / (dist / 1000.0)) if dist > 0 else float("nan"),
        "gap_min": float(g.min()),
        "collisions": int(collided.sum()),
        "moving_frac": float(moving.double().mean()),
        # the distance lost against the leader's progress: 100 (follower / leader distance - 1), pooled
        "distance_gap_vs_leader_pct": _pct(dist, dist_lead),
        "distance_lost_to_leader_km": float(dist_lead - dist) / 1000.0,
        "distance_lead_km": float(dist_lead) / 1000.0,
        "_per_event": {"fuel_ml": fuel_ev, "distance_m": dist_ev, "collided": collided},
    }
    stalls = stall_metrics(v, gap, rel, length, dt, a_emergency, gap_update)
    out["_per_event"].update(stalls.pop("_per_event"))
    out.update(stalls)
    if shield_active is not None:
        out["shield_active_frac"] = float(shield_active[step_m].double().mean())
    if emergency_brake is not None:
        out["emergency_brake_steps"] = int(emergency_brake[step_m].sum())
    return out


def public(m: dict) -> dict:
    """A metrics dict without its private (``_``) keys, for metrics.json."""
    return {k: v for k, v in m.items() if not k.startswith("_")}


def _pct(a, b) -> float:
    """100 (a / b - 1), nan when b is not positive."""
    return 100.0 * (float(a) / float(b) - 1.0) if float(b) > 0 else float("nan")


def _saving(a, b) -> float:
    """100 (1 - a / b), nan when b is not positive."""
    return 100.0 * (1.0 - float(a) / float(b)) if float(b) > 0 else float("nan")


def compare_to_reference(models: dict[str, dict], ref: str = "human") -> dict[str, dict]:
    """Add savings relative to ``ref`` over the events that both completed without a collision
    (same events, same steps): fuel, fuel per km, distance, and ``events_compared``."""
    base = models[ref]["_per_event"]
    out = {}
    for name, m in models.items():
        m = dict(m)
        e = m["_per_event"]
        if e["fuel_ml"].shape != base["fuel_ml"].shape:
            raise ValueError(f"model '{name}' was evaluated on other events than '{ref}'")
        ok = ~(e["collided"] | base["collided"])
        f, fb = e["fuel_ml"][ok].sum(), base["fuel_ml"][ok].sum()
        d, db = e["distance_m"][ok].sum(), base["distance_m"][ok].sum()
        m["events_compared"] = int(ok.sum())
        m["fuel_saving_vs_human_pct"] = _saving(f, fb)
        m["fuel_per_km_saving_vs_human_pct"] = _saving(f / d, fb / db) if float(d) > 0 else float("nan")
        m["distance_gap_vs_human_pct"] = _pct(d, db)
        out[name] = m
    return out
