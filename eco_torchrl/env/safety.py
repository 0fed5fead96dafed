"""The safety layer as a TensorDict module that wraps any policy (RL actor, IDM, MPC, a checkpoint).

``with_safety_filter(policy, safety, env_cfg)`` returns ``TensorDictSequential(policy, SafetyFilter)``: the
policy writes ``action``; the filter reads the raw state (``state`` = v, gap, rel, never
normalised), keeps the policy's command as ``action_policy``, and writes the applied ``action``
with the flags ``shield_active`` (the filter lowered the command) and ``emergency_brake`` (it
braked below ``env.a_min``).  The env must be built with ``safety_filter=True`` so that it accepts
actions down to ``env.a_emergency`` (see ``CarFollowingEnv``).  The rule is
``eco_torchrl.physics.safety``.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential

from ..params import EnvConfig, SafetyParams
from ..physics.safety import filter_accel


class SafetyFilter(TensorDictModuleBase):
    in_keys = ["state", "action"]
    out_keys = ["action", "action_policy", "shield_active", "emergency_brake"]

    def __init__(
        self,
        p: SafetyParams,
        a_min: float,
        a_max: float,
        a_emergency: float,
        dt: float = 0.1,
        gap_update: str = "trapezoid",
    ):
        super().__init__()
        if not a_emergency <= a_min:
            raise ValueError(f"env.a_emergency ({a_emergency}) must be <= env.a_min ({a_min})")
        self.p, self.a_min, self.a_max, self.a_emergency = p, a_min, a_max, a_emergency
        self.dt, self.gap_update = dt, gap_update

    @classmethod
    def of(cls, p: SafetyParams, env_cfg) -> "SafetyFilter":
        """The filter with ``p``'s rule under ``env_cfg``'s bounds and update (EnvConfig or its fields)."""
        e = EnvConfig.merged(env_cfg)
        return cls(p, e.a_min, e.a_max, e.a_emergency, e.dt, e.gap_update)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        for k, v in self._filtered(td.get("state"), td.get("action")).items():
            td.set(k, v)
        return td

    def tensor_plan(self):
        """``forward`` over a dict of tensors (``env.plan``)."""

        def plan(d: dict) -> None:
            d.update(self._filtered(d["state"], d["action"]))

        return plan

    def _filtered(self, s, a_pol) -> dict:
        """The entries the filter writes, in order: the policy's command, the applied one, the flags."""
        a, active, emergency = filter_accel(
            a_pol[..., 0],
            s[..., 0],
            s[..., 1],
            s[..., 2],
            self.p,
            self.a_min,
            self.a_max,
            self.a_emergency,
            self.dt,
            self.gap_update,
        )
        return {
            "action_policy": a_pol,
            "action": a.unsqueeze(-1).to(a_pol.dtype),
            "shield_active": active.unsqueeze(-1),
            "emergency_brake": emergency.unsqueeze(-1),
        }


def filter_params(p) -> SafetyParams | None:
    """The safety settings (``SafetyParams``, or a mapping of its fields) as the filter's parameters, or
    None when the layer is off (``enabled: false``, ``safety=none``) or absent."""
    if p is None:
        return None
    if not isinstance(p, SafetyParams):
        p = SafetyParams(**{k: p[k] for k in SafetyParams.__dataclass_fields__ if k in p})
    return p if p.enabled else None


def with_safety_filter(policy, p: SafetyParams | None, env_cfg):
    """``policy`` behind the safety filter (unchanged when ``p`` is None)."""
    if p is None:
        return policy
    return TensorDictSequential(policy, SafetyFilter.of(p, env_cfg))


def penalised_reward(reward, a_policy, a_applied, penalty: float):
    """The reward less ``penalty`` x |a_policy - a_applied| (m/s^2 the filter took off the command): what
    ``safety.penalty`` makes of every transition the filter changed."""
    return reward - penalty * (a_policy - a_applied).abs()
