"""Was a collision avoidable?  Pure batched tensor functions (no loop over vehicles).

Definition (the stress suite's, ``python -m eco_torchrl.stress``): take a collision of an event
at step k (the first recorded state with gap < 0).  Let t0 be the last *exogenous* change at or
before k: the latest lead jump (a cut-in or cut-out, ``EventSet.td["lead_jump"] != 0``) at a step
<= k, else 0 (the event start).  From the model's own recorded follower state at t0 (v, gap, rel,
after the jump), a follower brakes at the emergency bound ``a_emergency`` on every step (speed
floor 0, the env's ``step_kinematics`` and ``gap_update``, the same later lead jumps) against the
same lead trajectory to the event's end.  If its gap stays >= 0 the collision was **avoidable**
(some admissible braking from the last state the policy was not handed prevents it), otherwise
**unavoidable** (e.g. a cut-in closer than full braking can handle).
"""

from __future__ import annotations

import torch

from .kinematics import step_kinematics
from .metrics import valid_mask


def first_collision_step(gap: torch.Tensor, length: torch.Tensor) -> torch.Tensor:
    """[N] long: the first recorded step with gap < 0 (t < length), or -1 where there is none."""
    T = gap.shape[1]
    idx = torch.arange(T, device=gap.device)[None, :]
    hit = (gap < 0) & valid_mask(length, T)
    k = torch.where(hit, idx.expand_as(gap), torch.full_like(idx.expand_as(gap), T)).min(dim=1).values
    return torch.where(k < T, k, torch.full_like(k, -1))


def last_exogenous_step(lead_jump: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """[N] long: the latest step t <= k with a lead jump, else 0 (``k`` [N] long, >= 0)."""
    T = lead_jump.shape[1]
    idx = torch.arange(T, device=lead_jump.device)[None, :]
    m = (lead_jump != 0) & (idx <= k[:, None])
    return torch.where(m, idx.expand_as(lead_jump), torch.zeros_like(idx.expand_as(lead_jump))).max(dim=1).values


def emergency_brake_min_gap(
    v0, gap0, rel0, t0, v_lead, lead_jump, length, a_emergency: float, dt: float = 0.1, gap_update: str = "trapezoid"
) -> torch.Tensor:
    """[N]: the smallest gap of a follower that starts at step ``t0`` [N] in state (v0, gap0, rel0)
    and brakes at ``a_emergency`` every step to the end of its event (speed floor 0), against the
    lead speeds ``v_lead`` [N, T] with the gap jumps ``lead_jump`` [N, T] (added at their step)."""
    dtype = torch.float64
    v, gap, rel = v0.to(dtype).clone(), gap0.to(dtype).clone(), rel0.to(dtype).clone()
    vl, jumps = v_lead.to(dtype), lead_jump.to(dtype)
    a = torch.full_like(v, float(a_emergency))
    gmin = gap.clone()
    if v.numel() == 0:
        return gmin
    for t in range(int(t0.min()) + 1, int(length.max())):
        live = (t > t0) & (t < length)
        v_n, gap_n, rel_n = step_kinematics(v, gap, rel, a, vl[:, t], dt, 0.0, gap_update)
        gap_n = gap_n + jumps[:, t]
        v, gap, rel = torch.where(live, v_n, v), torch.where(live, gap_n, gap), torch.where(live, rel_n, rel)
        gmin = torch.where(live, torch.minimum(gmin, gap), gmin)
    return gmin


def classify_collisions(
    v,
    gap,
    rel,
    length,
    event_length,
    v_lead,
    lead_jump,
    a_emergency: float,
    dt: float = 0.1,
    gap_update: str = "trapezoid",
) -> dict[str, torch.Tensor]:
    """Collisions of recorded trajectories ([N, T] padded ``v``, ``gap``, ``rel``; ``length`` [N], the
    recorded states, which end at a collision) and whether each was avoidable (module docstring): the
    braking follower runs to ``event_length`` [N], the events' own lengths.  Returns [N] tensors
    ``collided``, ``avoidable``,
    ``step`` (collision step or -1), ``t0`` (its last exogenous change) and ``brake_gap_min`` (the
    emergency-braking follower's smallest gap; +inf where there was no collision)."""
    k = first_collision_step(gap, length)
    collided = k >= 0
    idx = collided.nonzero().squeeze(-1)
    t0_all = torch.zeros_like(k)
    brake = torch.full(k.shape, float("inf"), dtype=torch.float64, device=gap.device)
    if idx.numel():
        t0 = last_exogenous_step(lead_jump[idx], k[idx])
        s = lambda x: x[idx].gather(1, t0[:, None]).squeeze(1)  # noqa: E731
        brake[idx] = emergency_brake_min_gap(
            s(v), s(gap), s(rel), t0, v_lead[idx], lead_jump[idx], event_length[idx], a_emergency, dt, gap_update
        )
        t0_all[idx] = t0
    return {"collided": collided, "avoidable": collided & (brake >= 0), "step": k, "t0": t0_all, "brake_gap_min": brake}
