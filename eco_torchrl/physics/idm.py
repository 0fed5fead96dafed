"""Intelligent Driver Model (Treiber et al. 2000), batched over events.

Default parameters: GA-calibrated on NGSIM I-80 training events (Zhu et al.).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .kinematics import step_kinematics


class ParamError(ValueError):
    """A bad IDM parameter: ``key`` names it, ``why`` says what is wrong."""

    def __init__(self, key: str, why: str):
        super().__init__(f"IDM parameter {key} {why}")
        self.key, self.why = key, why


@dataclass
class IDMParams:
    """IDM parameters; also the typed schema of the ``idm`` config group (validated on construction)."""

    v0: float = 35.8446  # desired speed, m/s
    T: float = 1.0542  # desired time headway, s
    a: float = 0.8632  # max acceleration, m/s^2
    b: float = 0.1965  # comfortable deceleration, m/s^2
    delta: float = 1.4654  # acceleration exponent
    s0: float = 1.4038  # jam distance, m

    def __post_init__(self):
        for name in ("v0", "T", "a", "b", "delta"):
            if not getattr(self, name) > 0:
                raise ParamError(name, f"must be > 0, got {getattr(self, name)}")
        if not self.s0 >= 0:
            raise ParamError("s0", f"must be >= 0, got {self.s0}")


def idm_acceleration(
    v: torch.Tensor, gap: torch.Tensor, rel: torch.Tensor, p: IDMParams = IDMParams(), gap_eps: float = 0.1
) -> torch.Tensor:
    """IDM acceleration (m/s^2). ``rel`` = lead - follower speed; gap floored at ``gap_eps``."""
    dv = -rel  # approaching rate
    s_star = p.s0 + (v * p.T + v * dv / (2.0 * (p.a * p.b) ** 0.5)).clamp_min(0.0)
    free = (v.clamp_min(0.0) / p.v0) ** p.delta
    return p.a * (1.0 - free - (s_star / gap.clamp_min(gap_eps)) ** 2)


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

    All events advance together (a loop over time, none over vehicles).  Returns
    padded trajectories ``v, gap, rel, accel`` [N, T] (accel[:, t] is applied
    between t and t+1) and ``collided`` [N] (gap < 0 at some step < length).
    Steps past an event's length are filled with the last valid values.
    """
    N, T = v_lead.shape
    v = v0.clone()
    gap = gap0.clone()
    rel = v_lead[:, 0] - v
    V = torch.empty_like(v_lead)
    G = torch.empty_like(v_lead)
    R = torch.empty_like(v_lead)
    A = torch.zeros_like(v_lead)
    V[:, 0], G[:, 0], R[:, 0] = v, gap, rel
    for t in range(T - 1):
        alive = (t + 1) < length
        a = accel_fn(v, gap, rel).clamp(a_min, a_max)
        vn, gn, rn = step_kinematics(v, gap, rel, a, v_lead[:, t + 1], dt, v_min, gap_update)
        A[:, t] = torch.where(alive, a, torch.zeros_like(a))
        v = torch.where(alive, vn, v)
        gap = torch.where(alive, gn, gap)
        rel = torch.where(alive, rn, rel)
        V[:, t + 1], G[:, t + 1], R[:, t + 1] = v, gap, rel
    idx = torch.arange(T, device=v_lead.device)
    valid = idx[None, :] < length[:, None]
    collided = ((G < 0) & valid).any(dim=1)
    return {"v": V, "gap": G, "rel": R, "accel": A, "collided": collided}
