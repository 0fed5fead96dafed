"""What the actor observes (``env.obs``), a pure tensor function: the base state (v, gap, rel) and,
when configured, the last applied acceleration, the leader's acceleration and its past speeds.

The env, the recorded events (observation statistics, the critic diagnostic), the SUMO co-simulation
and the stress suite's probe all build the observation here, so one rule holds everywhere."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from ..params import OBS_BASE, OBS_FEATURES


def check_obs(names: Sequence[str], past: int, preview_s: float = 0.0, preview_points: int = 0, dt: float = 0.1):
    """``names`` as a tuple; ValueError ``env.<key>: ...`` unless it starts with (v, gap, rel) (what the
    safety filter, IDM and the gap range read by position) followed by distinct known features, each with
    the parameters it needs."""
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
    if "lead_preview" in names:
        if int(preview_points) < 1:
            raise ValueError(f"env.preview_points: lead_preview needs at least 1 point, got {preview_points}")
        if float(preview_s) / int(preview_points) < float(dt) - 1e-9:
            raise ValueError(
                f"env.preview_s: lead_preview's points are preview_s / preview_points apart, at least env.dt "
                f"({dt} s): got {preview_s} s over {preview_points} points"
            )
    return names


@dataclass(frozen=True)
class ObsSpec:
    """What the actor observes (``env.obs`` and the parameters of its features): what every checkpoint
    carries, so that every evaluation builds its observation as training did (``env.rollout.observed_by``).
    ``preview_s``/``preview_points`` matter only with ``lead_preview`` (else 0)."""

    names: tuple = OBS_BASE
    past: int = 0
    preview_s: float = 0.0
    preview_points: int = 0

    @classmethod
    def of(cls, e) -> "ObsSpec":
        """The spec of an ``EnvConfig`` (checked: ValueError ``env.<key>: ...``)."""
        names = check_obs(e.obs, e.obs_past, e.preview_s, e.preview_points, e.dt)
        pv = "lead_preview" in names
        return cls(names, int(e.obs_past), float(e.preview_s) if pv else 0.0, int(e.preview_points) if pv else 0)

    def env_fields(self) -> dict:
        """The ``EnvConfig`` fields that make this spec (``dataclasses.replace(env_cfg, **...)``)."""
        out = {"obs": list(self.names), "obs_past": int(self.past)}
        if "lead_preview" in self.names:
            out.update(preview_s=float(self.preview_s), preview_points=int(self.preview_points))
        return out

    @property
    def width(self) -> int:
        """Columns of the observation: one per feature, ``past`` for lead_speed_past, ``preview_points`` for
        lead_preview."""
        per = {"lead_speed_past": int(self.past), "lead_preview": int(self.preview_points)}
        return sum(per.get(n, 1) for n in self.names)

    @property
    def history(self) -> int:
        """How many past leader speeds the observation needs (v_lead[t-1], ..., v_lead[t-H])."""
        return max(int(self.past) if "lead_speed_past" in self.names else 0, 1 if "lead_accel" in self.names else 0)

    def preview_steps(self, dt: float) -> list[int]:
        """The preview's look-aheads in steps: k_j = round(j preview_s / (preview_points dt)), j = 1..points
        (empty without lead_preview)."""
        if "lead_preview" not in self.names:
            return []
        P = int(self.preview_points)
        return [int(round(j * float(self.preview_s) / (P * float(dt)))) for j in range(1, P + 1)]


def observation(spec: ObsSpec, v, gap, rel, a_prev, lead, dt: float, preview=None) -> torch.Tensor:
    """The observation [..., spec.width] at step t, columns in the order of ``spec.names``:

    - ``v``, ``gap``, ``rel``: the follower's speed (m/s), the gap (m), the leader's speed minus the
      follower's (m/s);
    - ``accel``: ``a_prev``, the acceleration the follower realised over the last step (m/s^2);
    - ``lead_accel``: (v_lead[t] - v_lead[t-1]) / dt, the leader's acceleration over the last step (m/s^2;
      0 at the event start), what a driver reads from brake lights;
    - ``lead_speed_past``: v_lead[t-1], ..., v_lead[t-past] (m/s), clamped at the event start;
    - ``lead_preview``: v_lead[t + k_j] - v_lead[t] at the look-aheads k_j of ``spec.preview_steps`` (m/s):
      a V2V preview of the leader's next ``preview_s`` seconds (``lead_preview``'s padding rule at an
      event's end: the last recorded speed held).

    ``lead`` [..., H + 1]: the leader's speeds v_lead[t], v_lead[t-1], ..., v_lead[t-H] (H =
    ``spec.history``; only its first column when no feature needs the past); ``preview`` [..., points]:
    v_lead[t + k_j] (needed with lead_preview)."""
    cols = []
    for n in spec.names:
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
            cols.append(lead[..., 1 : int(spec.past) + 1])
        elif n == "lead_preview":
            if preview is None:
                raise ValueError("env.obs: lead_preview needs the leader's future (this caller gives none)")
            cols.append(preview.to(lead.dtype) - lead[..., :1])
        else:
            raise ValueError(f"env.obs: unknown feature {n!r} (choose from {', '.join(OBS_FEATURES)})")
    return torch.cat([c.to(v.dtype) for c in cols], -1)


def past_speeds(v_lead: torch.Tensor, H: int) -> torch.Tensor:
    """[N, T] leader speeds -> [N, T, H + 1]: v_lead[t - j] for j = 0..H, clamped at step 0."""
    T = v_lead.shape[-1]
    t = torch.arange(T, device=v_lead.device)
    idx = torch.stack([(t - j).clamp_min(0) for j in range(H + 1)], -1)  # [T, H + 1]
    return v_lead[..., idx]


def future_speeds(v_lead: torch.Tensor, length: torch.Tensor, steps) -> torch.Tensor:
    """[N, T] leader speeds -> [N, T, K]: v_lead[t + k] for the look-aheads ``steps``, the last recorded
    speed v_lead[L - 1] held past each event's end (``lead_preview``'s rule, at every step)."""
    N, T = v_lead.shape
    t = torch.arange(T, device=v_lead.device)
    ev = torch.arange(N, device=v_lead.device)[:, None].expand(N, T)
    return lead_preview(v_lead, length, ev.reshape(-1), t.repeat(N), steps).reshape(N, T, -1)


def trajectory_observation(spec: ObsSpec, v, gap, rel, accel, a0, v_lead, dt: float, length=None) -> torch.Tensor:
    """The observation at every step of [N, T] trajectories: ``accel`` [N, T] the realised accelerations
    (a_t from state t to t+1), ``a0`` [N] the acceleration before the first step (the env's: the
    record's first), ``v_lead`` [N, T] the leader's speeds, ``length`` [N] the events' recorded steps (the
    preview's padding rule; default T); returns [N, T, spec.width]."""
    a_prev = torch.cat([a0.reshape(-1, 1).to(accel.dtype), accel[:, :-1]], 1)
    steps = spec.preview_steps(dt)
    preview = None
    if steps:
        L = torch.full((v_lead.shape[0],), v_lead.shape[1]) if length is None else length
        preview = future_speeds(v_lead, L, steps)
    return observation(spec, v, gap, rel, a_prev, past_speeds(v_lead, max(1, spec.history)), dt, preview)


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
