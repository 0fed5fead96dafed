"""A safe-distance rule and the acceleration cap it implies: pure tensor functions.

The rule is the longitudinal rule of RSS (Shalev-Shwartz, Shammah & Shashua 2017,
"On a Formal Model of Safe and Scalable Self-driving Cars"), written for this
project's discrete-time update so that it is *exact* on the 0.1 s grid:

    a state (v, gap, v_lead) is safe  <=>  margin >= 0, with
    margin = gap + D(v_lead, b_lead) - [ s0 + tau v + D(v, b) ] - eps

where D(u, b) is the distance a vehicle braking at ``b`` from speed ``u`` covers
under the simulator's own position update (``gap_update``), ``tau`` the follower's
response time, ``s0`` the standstill gap, ``b_lead`` the assumed hardest braking of
the leader, and ``b = min(|a_emergency|, b_lead)`` the follower's planned braking
(never harder than the leader's: then the smallest gap of the worst case is the
final standstill gap, so the rule covers every intermediate gap too).  ``eps``
covers the partial last step of either vehicle (<= b dt^2/2).

The safety filter keeps the *next* state safe: it caps the acceleration at the
largest ``a`` whose next speed v' = v + a dt satisfies, against a leader that
brakes at ``b_lead`` from now on,

    gap + D(v_lead, b_lead) - eps - s0 - travel(v, v') - tau v' - D(v', b) >= 0.

Invariance: from a safe state, braking at ``b`` always satisfies this (the step's
travel plus D(v', b) equals D(v, b), and tau v' <= tau v), so a follower that can
brake at ``b`` and stop (speed floor 0) never leaves the safe set while the leader
brakes no harder than ``b_lead``.  If the state is already unsafe (a cut-in) the
cap is -inf and the filter brakes at the emergency bound.
"""

from __future__ import annotations

import math

import torch

from ..params import SafetyParams


def _w(gap_update: str) -> float:
    """Weight of the old speed in the position update: trapezoid 1/2, forward 0."""
    if gap_update == "trapezoid":
        return 0.5
    if gap_update == "forward":
        return 0.0
    raise ValueError(f"gap_update must be 'trapezoid' or 'forward', got {gap_update!r}")


def braking_distance(u: torch.Tensor, b: float, dt: float, gap_update: str = "trapezoid") -> torch.Tensor:
    """Distance covered braking at ``b`` from ``u`` to 0 under the env's update (exact on the grid):
    u^2/(2b) + (w - 1/2) u dt (trapezoid: u^2/(2b); forward: u^2/(2b) - u dt/2)."""
    return u * u / (2.0 * b) + (_w(gap_update) - 0.5) * u * dt


def follower_decel(a_emergency: float, p: SafetyParams) -> float:
    """The follower's planned braking b = min(|a_emergency|, b_lead) (m/s^2, > 0)."""
    return min(abs(a_emergency), p.leader_decel)


def _eps(b: float, p: SafetyParams, dt: float) -> float:
    return 0.5 * p.leader_decel * dt * dt + 0.125 * b * dt * dt


def required_gap(v, v_lead, p: SafetyParams, a_emergency: float, dt: float = 0.1, gap_update: str = "trapezoid"):
    """The smallest safe gap (m) at follower speed ``v`` and leader speed ``v_lead``, never below 0
    (RSS's [.]_+: behind a much faster leader any non-negative gap is safe)."""
    b = follower_decel(a_emergency, p)
    d = (
        p.standstill_gap
        + p.reaction_time * v
        + braking_distance(v, b, dt, gap_update)
        - braking_distance(v_lead, p.leader_decel, dt, gap_update)
        + _eps(b, p, dt)
    )
    return d.clamp_min(0.0) if hasattr(d, "clamp_min") else d


def safety_margin(v, gap, rel, p: SafetyParams, a_emergency: float, dt: float = 0.1, gap_update: str = "trapezoid"):
    """Signed margin (m) of the safe-distance rule, gap - required_gap: >= 0 iff the state is safe."""
    return gap - required_gap(v, (v + rel).clamp_min(0.0), p, a_emergency, dt, gap_update)


def safe_accel_cap(
    v, gap, rel, p: SafetyParams, a_emergency: float, dt: float = 0.1, gap_update: str = "trapezoid"
) -> torch.Tensor:
    """The largest acceleration (m/s^2) that keeps the next state safe; -inf when no speed is."""
    b = follower_decel(a_emergency, p)
    w = _w(gap_update)
    v_lead = (v + rel).clamp_min(0.0)
    c = gap - p.standstill_gap - _eps(b, p, dt) + braking_distance(v_lead, p.leader_decel, dt, gap_update) - w * dt * v
    k = p.reaction_time + 0.5 * dt  # v' coefficient: step travel + response + the (w - 1/2) dt term
    v_next = b * (torch.sqrt(k * k + 2.0 * c.clamp_min(0.0) / b) - k)
    cap = (v_next - v) / dt
    return cap.masked_fill(c < 0, -math.inf)


def filter_accel(
    a_policy,
    v,
    gap,
    rel,
    p: SafetyParams,
    a_min: float,
    a_max: float,
    a_emergency: float,
    dt: float = 0.1,
    gap_update: str = "trapezoid",
):
    """The safety filter: (applied acceleration, intervened mask, emergency mask).

    The policy's command is held to its comfort bounds [a_min, a_max]; the filter lowers it to the
    safe cap when needed, down to ``a_emergency`` (below a_min is emergency braking)."""
    a_pol = a_policy.clamp(a_min, a_max)
    cap = safe_accel_cap(v, gap, rel, p, a_emergency, dt, gap_update)
    a = torch.minimum(a_pol, cap).clamp(a_emergency, a_max)
    return a, a < a_pol, a < a_min
