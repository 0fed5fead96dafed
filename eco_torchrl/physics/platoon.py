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
- initial state: the first position starts as the recorded follower did (whatever drives it); every car
  behind it at that speed, at the human drivers' equilibrium gap for it (``equilibrium_gap``), so a
  string starts in its steady state;
- a car behind whose gap goes below 0 has *collided*: counted (``collided`` [N, K]), and it goes on
  (IDM then brakes it as hard as it can) so that no car disappears from the string.
"""

from __future__ import annotations

import re

import torch

from ..params import EcoError, IDMParams, PlatoonParams
from .idm import idm_acceleration
from .indicators import ttc
from .kinematics import gap_update_of, realised_accel
from .metrics import step_masks, valid_mask

ROLES = ("av", "human")
_TOKEN = re.compile(r"^(av|human)(?:\*([0-9]+))?$")


class PatternError(EcoError, ValueError):
    """A ``platoon.pattern`` that does not describe a string; ``str(e)`` says why."""


def parse_pattern(pattern: str) -> list[str]:
    """``"av human*5"`` -> ``["av", "human", "human", "human", "human", "human"]``."""
    if not isinstance(pattern, str) or not pattern.strip():
        raise PatternError(
            f"must be a non-empty string of {'/'.join(ROLES)} words (e.g. 'av human*5'), got {pattern!r}"
        )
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
    """How many human drivers follow the controlled car in a string led by one controlled car
    (``"av human*<n>"``: n; ``"av"``: 0), the strings that training and the stress suite simulate; any
    other string raises ``PatternError`` saying so (``evaluate.py`` drives every pattern: ``runs``)."""
    roles = parse_pattern(pattern)
    if roles[0] != "av" or "av" in roles[1:]:
        raise PatternError(
            f"{pattern!r}: training and the stress suite take strings led by one controlled car "
            "('av', 'av human*<n>'); evaluate.py takes any"
        )
    return len(roles) - 1


def runs(roles: list[str]) -> list[tuple[str, int]]:
    """The string as runs of one role: ``["av", "human", "human", "av"]`` -> ``[("av", 1), ("human", 2), ("av", 1)]``."""
    out: list[tuple[str, int]] = []
    for r in roles:
        if out and out[-1][0] == r:
            out[-1] = (r, out[-1][1] + 1)
        else:
            out.append((r, 1))
    return out


def equilibrium_gap(v: torch.Tensor, p: IDMParams) -> torch.Tensor:
    """IDM's steady-state gap at speed ``v`` behind a car at the same speed:
    s_e = (s0 + v T) / sqrt(1 - (v / v0)^delta), for 0 <= v < v0 (at v >= v0, no steady state: s0 + v T
    over the floor of 1e-3 under the root)."""
    root = (1.0 - (v.clamp_min(0.0) / p.v0) ** p.delta).clamp_min(1e-3).sqrt()
    return (p.s0 + v.clamp_min(0.0) * p.T) / root


def drivers_step(
    v: torch.Tensor,
    gap: torch.Tensor,
    v_ahead: torch.Tensor,
    v_ahead_next_first: torch.Tensor,
    p: IDMParams,
    b_max: float,
    dt: float,
    gap_update: str,
):
    """One step of K human drivers [N, K] behind a first car whose speed is ``v_ahead[:, 0]`` now and
    ``v_ahead_next_first`` [N] next; ``v_ahead`` [N, K]: each driver's car ahead now. Returns
    (v', gap', the command, the realised acceleration), all [N, K]."""
    rel = v_ahead - v
    a = idm_acceleration(v, gap, rel, p).clamp_min(-float(b_max))
    v_n = (v + a * dt).clamp_min(0.0)  # step_kinematics' speed update: every car's, before any car's gap
    ahead_next = torch.cat([v_ahead_next_first[:, None], v_n[:, :-1]], dim=1)
    gap_n = gap_update_of(gap, rel, ahead_next - v_n, dt, gap_update)
    return v_n, gap_n, a, realised_accel(v, a, v_n, dt)


@torch.no_grad()
def simulate_behind(
    v_first: torch.Tensor,
    length: torch.Tensor,
    k: int,
    params: PlatoonParams,
    driver: IDMParams,
    dt: float = 0.1,
    gap_update: str = "trapezoid",
    start: tuple | None = None,
    lead_jump: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """``k`` human drivers behind a first car with speeds ``v_first`` [N, T] (its recorded trajectory:
    any model's, the human replay's, or the recorded leader's) over each event's ``length`` [N] states.
    ``start``: (v0 [N], gap0 [N]) of the first driver, and v0 of every other one (default: every driver
    at the first car's initial speed, at the equilibrium gap); ``lead_jump`` [N, T]: gap jumps of the first driver (a cut-in ahead of it). Returns ``v, gap,
    rel, accel`` (realised; accel[..., t] applied from t to t+1) [N, k, T] (float64) and ``collided``
    [N, k]; past an event's length the last state is kept and the acceleration is 0."""
    N, T = v_first.shape
    vf = v_first.double()
    v0 = vf[:, :1] if start is None else start[0].double()[:, None]
    v = v0.expand(N, k).clone()
    gap = equilibrium_gap(v, driver)
    if start is not None:
        gap[:, 0] = start[1].double()
    jump = None if lead_jump is None else lead_jump.double()
    V, G, A = [v], [gap], []
    for t in range(T - 1):
        alive = ((t + 1) < length)[:, None]
        ahead = torch.cat([vf[:, t : t + 1], v[:, :-1]], dim=1)
        vn, gn, _, a_real = drivers_step(v, gap, ahead, vf[:, t + 1], driver, params.b_max, dt, gap_update)
        if jump is not None:
            gn = torch.cat([gn[:, :1] + jump[:, t + 1 : t + 2], gn[:, 1:]], dim=1)
        A.append(torch.where(alive, a_real, torch.zeros_like(a_real)))
        v, gap = torch.where(alive, vn, v), torch.where(alive, gn, gap)
        V.append(v), G.append(gap)
    A.append(torch.zeros_like(v))
    V, G, A = (torch.stack(x, dim=-1) for x in (V, G, A))
    ahead = torch.cat([vf[:, None, :], V[:, :-1]], dim=1)
    collided = ((G < 0) & valid_mask(length, T)[:, None, :]).any(-1)
    return {"v": V, "gap": G, "rel": ahead - V, "accel": A, "collided": collided}


def _masked_std(x: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """The std over the last two dims [..., N, T] of ``x`` where ``m`` (unbiased, as torch.std)."""
    n = m.sum((-2, -1)).double()
    mean = (x * m).sum((-2, -1)) / n
    var = (((x - mean[..., None, None]) ** 2) * m).sum((-2, -1)) / (n - 1).clamp_min(1)
    return var.sqrt()


def string_stats(
    cars: list[dict], v_lead: torch.Tensor, lead_length: torch.Tensor, first_behind: int, dt: float = 0.1
) -> dict[str, torch.Tensor]:
    """The string's oscillations and the safety behind. ``cars``: per position (front to back) a dict of
    [N, T] ``v``, ``accel`` (realised), ``gap``, ``rel`` and [N] ``length``; ``first_behind``: the first
    position counted as "behind" (the one after the first controlled car). Returns the speed and
    acceleration std of each position over its own valid states (steps) [P] and of the recorded leader
    (its acceleration from its speeds) over the events' ``lead_length``; behind: the min gap (m), the min
    TTC of an approaching state (s), the hardest realised braking (m/s^2), and collisions per position
    [P - first_behind]."""
    V = torch.stack([c["v"].double() for c in cars])  # [P, N, T]
    A = torch.stack([c["accel"].double() for c in cars])
    G = torch.stack([c["gap"].double() for c in cars])
    R = torch.stack([c["rel"].double() for c in cars])
    T = V.shape[-1]
    state = torch.stack([step_masks(c["length"], T)[0] for c in cars])
    step = torch.stack([step_masks(c["length"], T)[1] for c in cars])
    lead = v_lead.double()
    lead_a = torch.zeros_like(lead)
    lead_a[:, :-1] = (lead[:, 1:] - lead[:, :-1]) / dt
    lead_state, lead_step, _ = step_masks(lead_length, T)
    b = slice(first_behind, None)
    g, r, a = G[b][state[b]], R[b][state[b]], A[b][step[b]]
    t = ttc(g, r)
    approaching = r < 0
    nan = torch.tensor(float("nan"))
    return {
        "speed_std": _masked_std(V, state),
        "accel_std": _masked_std(A, step),
        "lead_speed_std": lead[lead_state].std(),
        "lead_accel_std": lead_a[lead_step].std(),
        "gap_min": g.min() if g.numel() else nan,
        "ttc_min": t[approaching].min() if bool(approaching.any()) else torch.tensor(float("inf")),
        "accel_min": a.min() if a.numel() else nan,
        "collisions": ((G[b] < 0) & state[b]).any(-1).sum(-1),
    }
