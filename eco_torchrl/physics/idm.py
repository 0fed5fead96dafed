"""Intelligent Driver Model (Treiber et al. 2000), batched over events and over parameter sets.

Default parameters: GA-calibrated on NGSIM I-80 training events (Zhu et al.).

Population batching (calibration): ``idm_acceleration`` takes the parameters either as an
``IDMParams`` (scalars) or as a tensor whose last dimension is ``PARAM_NAMES`` and whose other
dimensions broadcast with the state, e.g. params [P, 1, 6] against states [P, N]. ``simulate``
accepts initial states with leading dimensions ([P, N]) against one set of recorded leads
[N, T], so P candidates x N events advance as one tensor batch (a loop over time only).
"""

from __future__ import annotations

import torch

from ..params import PARAM_NAMES, IDMParams
from .kinematics import realised_accel, step_kinematics
from .metrics import valid_mask


def idm_acceleration(
    v: torch.Tensor,
    gap: torch.Tensor,
    rel: torch.Tensor,
    p: IDMParams | torch.Tensor = IDMParams(),
    gap_eps: float = 0.1,
) -> torch.Tensor:
    """IDM acceleration (m/s^2). ``rel`` = lead - follower speed; gap floored at ``gap_eps``.
    ``p``: an ``IDMParams`` or a tensor [..., 6] (``PARAM_NAMES``) broadcasting with the state."""
    if isinstance(p, torch.Tensor):
        v0, T, a, b, delta, s0 = p.unbind(-1)
    else:
        v0, T, a, b, delta, s0 = (getattr(p, n) for n in PARAM_NAMES)
    dv = -rel  # approaching rate
    s_star = s0 + (v * T + v * dv / (2.0 * (a * b) ** 0.5)).clamp_min(0.0)
    free = (v.clamp_min(0.0) / v0) ** delta
    return a * (1.0 - free - (s_star / gap.clamp_min(gap_eps)) ** 2)


def simulate(
    gap0: torch.Tensor,
    v0: torch.Tensor,
    v_lead: torch.Tensor,
    length: torch.Tensor,
    accel_fn,
    dt: float = 0.1,
    v_min: float = 0.0,
    a_min: float = -float("inf"),
    a_max: float = float("inf"),
    gap_update: str = "trapezoid",
) -> dict[str, torch.Tensor]:
    """Drive N followers against recorded lead speeds ``v_lead`` [N, T] with ``accel_fn(v, gap, rel)``.

    All events advance together (a loop over time, none over vehicles).  ``gap0`` and ``v0``
    are [N] or carry leading batch dimensions, e.g. [P, N] for P parameter sets on the same
    events.  Returns padded trajectories ``v, gap, rel, accel`` [..., N, T] (accel[..., t] is
    the acceleration realised between t and t+1: ``realised_accel``, 0 at the speed floor) and ``collided`` [..., N] (gap < 0 at some step < length).
    Steps past an event's length are filled with the last valid values.  Differentiable
    (autograd) through ``accel_fn`` wherever the clamps are not active.
    """
    N, T = v_lead.shape
    gap0, v0 = torch.broadcast_tensors(gap0, v0)
    v = v0
    gap = gap0
    rel = v_lead[:, 0] - v
    V, G, R, A = [v], [gap], [rel], []
    for t in range(T - 1):
        alive = (t + 1) < length
        a = accel_fn(v, gap, rel).clamp(a_min, a_max)
        vn, gn, rn = step_kinematics(v, gap, rel, a, v_lead[:, t + 1], dt, v_min, gap_update)
        A.append(torch.where(alive, realised_accel(v, a, vn, dt), torch.zeros_like(a)))
        v = torch.where(alive, vn, v)
        gap = torch.where(alive, gn, gap)
        rel = torch.where(alive, rn, rel)
        V.append(v), G.append(gap), R.append(rel)
    A.append(torch.zeros_like(v))
    V, G, R, A = (torch.stack(x, dim=-1) for x in (V, G, R, A))
    collided = ((G < 0) & valid_mask(length, T)).any(dim=-1)
    return {"v": V, "gap": G, "rel": R, "accel": A, "collided": collided}
