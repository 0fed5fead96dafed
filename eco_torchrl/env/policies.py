"""Non-learned policies as TensorDict modules over the env's keys: IDM and human replay."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from ..data import EventSet
from ..physics import IDMParams, idm_acceleration


class _IDM(nn.Module):
    def __init__(self, p: IDMParams):
        super().__init__()
        self.p = p

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return idm_acceleration(obs[..., 0], obs[..., 1], obs[..., 2], self.p).unsqueeze(-1)


class _Replay(nn.Module):
    def __init__(self, accel: torch.Tensor):
        super().__init__()
        self.register_buffer("accel", accel)

    def forward(self, event: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        T = self.accel.shape[1]
        return self.accel.reshape(-1).index_select(0, event * T + t.clamp_max(T - 1)).unsqueeze(-1)


def idm_policy(p: IDMParams = IDMParams(), key: str = "observation") -> TensorDictModule:
    """IDM acceleration from ``observation`` = (v, gap, rel) (``key="state"``: from the raw state, whatever
    the env's observation holds: IDM beside a policy that observes more, in one batch)."""
    return TensorDictModule(_IDM(p), in_keys=[key], out_keys=["action"])


def replay_policy(accel: torch.Tensor, dtype=torch.float32) -> TensorDictModule:
    """Replays a fixed acceleration plan ``accel`` [N, T] (a_t of event n at step t) of the env's events."""
    return TensorDictModule(_Replay(accel.to(dtype)), in_keys=["event", "t"], out_keys=["action"])


def human_policy(events: EventSet, dt: float = 0.1, dtype=torch.float32) -> TensorDictModule:
    """Replays the recorded follower acceleration (v_{t+1}-v_t)/dt of the env's own events."""
    return replay_policy(events.human_accel(dt), dtype)
