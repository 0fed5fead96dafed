"""What the actor observes (``env.obs``), a pure tensor function: the base state (v, gap, rel) and,
when configured, the last applied acceleration, the leader's acceleration and its past speeds.

The env, the recorded events (observation statistics, the critic diagnostic), the SUMO co-simulation
and the stress suite's probe all build the observation here, so one rule holds everywhere."""

from __future__ import annotations

from typing import Sequence

import torch

from ..params import OBS_BASE, OBS_FEATURES


def check_obs(names: Sequence[str], past: int) -> tuple[str, ...]:
    """``names`` as a tuple; ValueError ``env.obs: ...`` unless it starts with (v, gap, rel) (what the
    safety filter, IDM and the gap range read by position) followed by distinct known features."""
    names = tuple(str(n) for n in names)
    if names[:3] != OBS_BASE:
        raise ValueError(f"env.obs: must start with {', '.join(OBS_BASE)} (the base state), got {list(names)}")
    bad = [n for n in names if n not in OBS_FEATURES]
    if bad:
        raise ValueError(f"env.obs: unknown feature {bad[0]!r} (choose from {', '.join(OBS_FEATURES)})")
    if len(set(names)) != len(names):
        raise ValueError(f"env.obs: a feature is listed twice: {list(names)}")
    if "lead_speed_past" in names and int(past) < 1:
        raise ValueError(f"env.obs_past: lead_speed_past needs env.obs_past >= 1 steps, got {past}")
    return names


def obs_width(names: Sequence[str], past: int) -> int:
    """Columns of the observation: one per feature, ``past`` for ``lead_speed_past``."""
    return sum(int(past) if n == "lead_speed_past" else 1 for n in names)


def lead_history(names: Sequence[str], past: int) -> int:
    """How many past leader speeds the observation needs (v_lead[t-1], ..., v_lead[t-H])."""
    return max(int(past) if "lead_speed_past" in names else 0, 1 if "lead_accel" in names else 0)


def observation(names: Sequence[str], past: int, v, gap, rel, a_prev, lead, dt: float) -> torch.Tensor:
    """The observation [..., obs_width] at step t, columns in the order of ``names``:

    - ``v``, ``gap``, ``rel``: the follower's speed (m/s), the gap (m), the leader's speed minus the
      follower's (m/s);
    - ``accel``: ``a_prev``, the acceleration the follower realised over the last step (m/s^2);
    - ``lead_accel``: (v_lead[t] - v_lead[t-1]) / dt, the leader's acceleration over the last step (m/s^2;
      0 at the event start), what a driver reads from brake lights;
    - ``lead_speed_past``: v_lead[t-1], ..., v_lead[t-past] (m/s), clamped at the event start.

    ``lead`` [..., H + 1]: the leader's speeds v_lead[t], v_lead[t-1], ..., v_lead[t-H] (H =
    ``lead_history``; only its first column when no feature needs the past)."""
    cols = []
    for n in names:
        if n == "v":
            cols.append(v.unsqueeze(-1))
        elif n == "gap":
            cols.append(gap.unsqueeze(-1))
        elif n == "rel":
            cols.append(rel.unsqueeze(-1))
        elif n == "accel":
            cols.append(a_prev.unsqueeze(-1))
        elif n == "lead_accel":
            cols.append(((lead[..., 0] - lead[..., 1]) / dt).unsqueeze(-1))
        elif n == "lead_speed_past":
            cols.append(lead[..., 1 : int(past) + 1])
        else:
            raise ValueError(f"env.obs: unknown feature {n!r} (choose from {', '.join(OBS_FEATURES)})")
    return torch.cat([c.to(v.dtype) for c in cols], -1)


def past_speeds(v_lead: torch.Tensor, H: int) -> torch.Tensor:
    """[N, T] leader speeds -> [N, T, H + 1]: v_lead[t - j] for j = 0..H, clamped at step 0."""
    T = v_lead.shape[-1]
    t = torch.arange(T, device=v_lead.device)
    idx = torch.stack([(t - j).clamp_min(0) for j in range(H + 1)], -1)  # [T, H + 1]
    return v_lead[..., idx]


def trajectory_observation(names: Sequence[str], past: int, v, gap, rel, accel, a0, v_lead, dt: float) -> torch.Tensor:
    """The observation at every step of [N, T] trajectories: ``accel`` [N, T] the realised accelerations
    (a_t from state t to t+1), ``a0`` [N] the acceleration before the first step (the env's: the
    record's first), ``v_lead`` [N, T] the leader's speeds; returns [N, T, obs_width]."""
    a_prev = torch.cat([a0.reshape(-1, 1).to(accel.dtype), accel[:, :-1]], 1)
    return observation(names, past, v, gap, rel, a_prev, past_speeds(v_lead, max(1, lead_history(names, past))), dt)


def lead_preview(v_lead: torch.Tensor, length: torch.Tensor, ev: torch.Tensor, t: torch.Tensor, steps) -> torch.Tensor:
    """The preview of the leader (a V2V message of its next seconds): [B, K] its speeds
    v_lead[ev, t + k] for the look-aheads ``steps`` [K] (steps of dt), its last recorded speed
    v_lead[ev, L - 1] held past the event's end (the padding rule: a leader whose record ends is
    assumed to keep its speed). ``v_lead`` [N, T] the events' leader speeds, ``length`` [N] their
    recorded steps L, ``ev`` and ``t`` [B] each slot's event and step."""
    steps = torch.as_tensor(steps, device=v_lead.device).long()
    ev, t = ev.reshape(-1).long().to(v_lead.device), t.reshape(-1).long().to(v_lead.device)
    last = (length.to(v_lead.device).long()[ev] - 1).clamp_min(0)
    idx = torch.minimum(t[:, None] + steps[None, :], last[:, None])
    return v_lead[ev[:, None], idx]


def preview_noise_std(steps, dt: float, noise: float) -> torch.Tensor:
    """[K] std of the preview's forecast error at each look-ahead: ``noise`` x sqrt(look-ahead in s)
    (m/s; a random walk's growth: a forecast a second ahead is off by ``noise``)."""
    return float(noise) * (torch.as_tensor(steps, dtype=torch.float64) * float(dt)).sqrt()
