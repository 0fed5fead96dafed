"""The paper's state update, shared by the environment and the IDM simulator."""

from __future__ import annotations

import torch


def step_kinematics(
    v: torch.Tensor,
    gap: torch.Tensor,
    rel: torch.Tensor,
    a: torch.Tensor,
    v_lead_next: torch.Tensor,
    dt: float = 0.1,
    v_min: float | None = 0.0,
    gap_update: str = "trapezoid",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One step: v' = max(v + a dt, v_min); rel' = v_lead' - v'; gap' from rel and rel'.

    ``gap_update="trapezoid"`` (the paper): gap' = gap + dt (rel + rel') / 2.
    ``gap_update="forward"`` (the convention the NGSIM files follow): gap' = gap + dt rel'.
    ``v_min=None``: no floor; then only + - * are used, so the same update also runs on CasADi
    symbols (the oracle's NLP, which enforces v' >= v_min as a constraint instead).
    """
    v_next = v + a * dt if v_min is None else (v + a * dt).clamp_min(v_min)
    rel_next = v_lead_next - v_next
    return v_next, gap_update_of(gap, rel, rel_next, dt, gap_update), rel_next


def gap_update_of(gap, rel, rel_next, dt: float = 0.1, gap_update: str = "trapezoid"):
    """The gap after a step from the relative speeds before and after it (``step_kinematics``' rule)."""
    if gap_update == "trapezoid":
        return gap + 0.5 * dt * (rel + rel_next)
    if gap_update == "forward":
        return gap + dt * rel_next
    raise ValueError(f"gap_update must be 'trapezoid' or 'forward', got {gap_update!r}")


def realised_accel(v: torch.Tensor, a: torch.Tensor, v_next: torch.Tensor, dt: float = 0.1) -> torch.Tensor:
    """The acceleration the car realised over a step from ``v`` with command ``a`` to ``v_next``:
    the command itself where the speed floor did not bind (bit for bit), else ``(v_next - v) / dt``
    (0 for a car held at the floor: commanding -2 m/s^2 at a standstill moves nothing, so it
    burns, jerks and brakes nothing either). Every recorded, rewarded and reported acceleration
    is this one; the command is kept beside it (``accel_cmd``)."""
    return torch.where(v_next > v + a * dt, (v_next - v) / dt, a)
