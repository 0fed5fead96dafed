"""The string behind the controlled car: human drivers following it, all positions of all events
stepped as one [N, K] tensor batch (a loop over time only, none over vehicles or events).

Pattern: ``platoon.pattern`` names the string behind the recorded leader, front to back, in words
``av`` (the evaluated model) and ``human`` (the human drivers' model), each optionally ``*n``:
``"av"`` (the car alone: every number as without a string), ``"av human*5"`` (five humans behind it).

Rules (docs/platoon.md):
- every car behind runs IDM with ``PlatoonParams.driver``'s parameters (default: the GA-calibrated
  IDM of Zhu et al.), clamped to ``[-b_max, +inf)``: a car brakes at most ``b_max`` m/s^2 (8: full
  braking on dry asphalt, the same limit as ``env.a_emergency``) and never reverses (speed >= 0);
- all cars update at once from the state at t (the car ahead's speed at t+1 enters the gap update,
  as the recorded leader's does for the first follower): the env's own ``step_kinematics``;
- initial state: every car behind starts at the first follower's initial speed, at its model's
  equilibrium gap for that speed (``equilibrium_gap``), so a string starts in its steady state;
- a car behind whose gap goes below 0 has *collided*: counted (``collided`` [N, K]), and it goes on
  (IDM then brakes it as hard as it can) so that no car disappears from the string.
"""

from __future__ import annotations

import re

import torch

from ..params import IDMParams, PlatoonParams
from .idm import idm_acceleration
from .indicators import ttc
from .kinematics import realised_accel, step_kinematics
from .metrics import step_masks, valid_mask

ROLES = ("av", "human")
_TOKEN = re.compile(r"^(av|human)(?:\*([0-9]+))?$")


class PatternError(ValueError):
    """A ``platoon.pattern`` that does not describe a string; ``str(e)`` says why."""


def parse_pattern(pattern: str) -> list[str]:
    """``"av human*5"`` -> ``["av", "human", "human", "human", "human", "human"]``."""
    if not isinstance(pattern, str) or not pattern.strip():
        raise PatternError(f"must be a non-empty string of {'/'.join(ROLES)} words (e.g. 'av human*5'), got {pattern!r}")
    roles: list[str] = []
    for tok in pattern.split():
        m = _TOKEN.match(tok)
        if m is None or (m.group(2) is not None and int(m.group(2)) < 1):
            raise PatternError(f"'{tok}' is not av, human, av*<n> or human*<n> (n >= 1), in {pattern!r}")
        roles += [m.group(1)] * (int(m.group(2)) if m.group(2) else 1)
    if "av" not in roles:
        raise PatternError(f"names no controlled car (av), in {pattern!r}")
    return roles


def humans_behind(pattern: str) -> int:
    """How many human drivers follow the controlled car in ``pattern``, for the strings this release
    simulates: one controlled car first, humans behind it. Other strings (humans ahead of it, more than
    one controlled car) raise ``PatternError`` saying so."""
    roles = parse_pattern(pattern)
    if roles[0] != "av" or "av" in roles[1:]:
        raise PatternError(f"{pattern!r}: only strings led by one controlled car ('av', 'av human*<n>') are "
                           "simulated so far; humans ahead of it or a second controlled car are not")
    return len(roles) - 1


def equilibrium_gap(v: torch.Tensor, p: IDMParams) -> torch.Tensor:
    """IDM's steady-state gap at speed ``v`` behind a car at the same speed:
    s_e = (s0 + v T) / sqrt(1 - (v / v0)^delta), for 0 <= v < v0 (at v >= v0, no steady state: s0 + v T
    over the floor of 1e-3 under the root)."""
    root = (1.0 - (v.clamp_min(0.0) / p.v0) ** p.delta).clamp_min(1e-3).sqrt()
    return (p.s0 + v.clamp_min(0.0) * p.T) / root


def drivers_step(v: torch.Tensor, gap: torch.Tensor, v_ahead: torch.Tensor, v_ahead_next_first: torch.Tensor,
                 p: IDMParams, b_max: float, dt: float, gap_update: str):
    """One step of K human drivers [N, K] behind a first car whose speed is ``v_ahead[:, 0]`` now and
    ``v_ahead_next_first`` [N] next; ``v_ahead`` [N, K]: each driver's car ahead now. Returns
    (v', gap', the command, the realised acceleration), all [N, K]."""
    a = idm_acceleration(v, gap, v_ahead - v, p).clamp_min(-float(b_max))
    v_next = (v + a * dt).clamp_min(0.0)
    ahead_next = torch.cat([v_ahead_next_first[:, None], v_next[:, :-1]], dim=1)
    v_n, gap_n, _ = step_kinematics(v, gap, v_ahead - v, a, ahead_next, dt, 0.0, gap_update)
    return v_n, gap_n, a, realised_accel(v, a, v_n, dt)


@torch.no_grad()
def simulate_behind(v_first: torch.Tensor, length: torch.Tensor, k: int, params: PlatoonParams, driver: IDMParams,
                    dt: float = 0.1, gap_update: str = "trapezoid") -> dict[str, torch.Tensor]:
    """``k`` human drivers behind a first car with speeds ``v_first`` [N, T] (its recorded trajectory:
    any model's, the human replay's) over each event's ``length`` [N] states. Returns ``v, gap, rel,
    accel`` (realised; accel[..., t] applied from t to t+1) [N, k, T] (float64) and ``collided`` [N, k];
    past an event's length the last state is kept and the acceleration is 0."""
    N, T = v_first.shape
    vf = v_first.double()
    v = vf[:, :1].expand(N, k).clone()
    gap = equilibrium_gap(v, driver)
    V, G, A = [v], [gap], []
    for t in range(T - 1):
        alive = ((t + 1) < length)[:, None]
        ahead = torch.cat([vf[:, t:t + 1], v[:, :-1]], dim=1)
        vn, gn, _, a_real = drivers_step(v, gap, ahead, vf[:, t + 1], driver, params.b_max, dt, gap_update)
        A.append(torch.where(alive, a_real, torch.zeros_like(a_real)))
        v, gap = torch.where(alive, vn, v), torch.where(alive, gn, gap)
        V.append(v), G.append(gap)
    A.append(torch.zeros_like(v))
    V, G, A = (torch.stack(x, dim=-1) for x in (V, G, A))
    ahead = torch.cat([vf[:, None, :], V[:, :-1]], dim=1)
    collided = ((G < 0) & valid_mask(length, T)[:, None, :]).any(-1)
    return {"v": V, "gap": G, "rel": ahead - V, "accel": A, "collided": collided}


def string_stats(v_first: torch.Tensor, a_first: torch.Tensor, behind: dict, v_lead: torch.Tensor,
                 length: torch.Tensor, dt: float = 0.1) -> dict[str, torch.Tensor]:
    """The string's oscillations and the safety behind, over each event's valid states (steps for the
    accelerations): the speed and acceleration std of each position (0: the first follower, 1..k: the
    cars behind; [k + 1]) and of the recorded leader (its acceleration from its speeds); the cars
    behind's min gap (m), min TTC (s, approaching states only), hardest realised braking (m/s^2) and
    collisions per position [k]."""
    V = torch.cat([v_first.double()[:, None], behind["v"]], dim=1)  # [N, P, T]
    A = torch.cat([a_first.double()[:, None], behind["accel"]], dim=1)
    state_m, step_m, _ = step_masks(length, V.shape[-1])
    v_std = V.transpose(0, 1)[:, state_m].std(-1)  # every position over the same states: [P]
    a_std = A.transpose(0, 1)[:, step_m].std(-1)
    lead = v_lead.double()
    lead_a = torch.zeros_like(lead)
    lead_a[:, :-1] = (lead[:, 1:] - lead[:, :-1]) / dt
    k = behind["v"].shape[1]
    bm = state_m[:, None].expand(-1, k, -1)
    g, r = behind["gap"][bm], behind["rel"][bm]
    t = ttc(g, r)
    approaching = r < 0
    nan = torch.tensor(float("nan"))
    return {"speed_std": v_std, "accel_std": a_std,
            "lead_speed_std": lead[state_m].std(), "lead_accel_std": lead_a[step_m].std(),
            "gap_min": g.min() if g.numel() else nan,
            "ttc_min": t[approaching].min() if bool(approaching.any()) else torch.tensor(float("inf")),
            "accel_min": behind["accel"][step_m[:, None].expand(-1, k, -1)].min() if g.numel() else nan,
            "collisions": behind["collided"].sum(0)}
