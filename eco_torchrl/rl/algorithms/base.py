"""What an off-policy actor-critic algorithm is to the trainer (``Algorithm``), and the networks the
algorithms share: the deterministic tanh actor (DDPG, TD3), the tanh-normal actor (the SAC family) and
the critic Q(observation, action), each of ``members`` stacked members
(``population.StackedMLP``)."""

from __future__ import annotations

import math
from functools import cache
from typing import ClassVar

import torch
from tensordict.nn import InteractionType, TensorDictModule, TensorDictSequential
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhModule, TanhNormal, ValueOperator
from torchrl.objectives import ValueEstimators

from ..population import StackedMLP

OBS_KEY = "observation"


def deterministic_actor(hidden: list, obs_dim: int, action_spec, members: int = 1) -> TensorDictSequential:
    """observation -> tanh-bounded acceleration, ``members`` stacked (input [P, ...])."""
    net = StackedMLP(members, obs_dim, action_spec.shape[-1], list(hidden))
    return TensorDictSequential(
        TensorDictModule(net, in_keys=[OBS_KEY], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec),
    )


class MemberTemperature(nn.Module):
    """Each member's entropy temperature, a parameter of the SAC family's actor: ``log_alpha`` [P]
    (``members``), clamped to ``bounds`` (log-space, each None or a float) where the loss clamps it. The last
    layer of the actor's network: ``forward((loc, scale))`` -> (loc, scale, the temperature exp(log_alpha)
    of each row's member, detached, shaped as the rows ``loc.shape[:-1]``, member-major as
    ``StackedLinear`` reads them)."""

    def __init__(self, members: int, alpha_init: float, bounds: tuple = (None, None)):
        super().__init__()
        self.log_alpha = nn.Parameter(torch.full((members,), math.log(alpha_init)))
        self.bounds = bounds

    def clamped(self, log_alpha: torch.Tensor) -> torch.Tensor:
        lo, hi = self.bounds
        return log_alpha if lo is None and hi is None else log_alpha.clamp(lo, hi)

    def rows(self, values: torch.Tensor, shape: torch.Size) -> torch.Tensor:
        """``values`` [P] (one per member) laid out over rows of ``shape``, member-major: a flat batch [P x n]
        or [P, ...] in its last dims (REDQ's [2, P x n]: its rows ``shape[-1:]``)."""
        P = values.shape[0]
        return values.view(P, 1).expand(P, shape.numel() // P).reshape(shape)

    def forward(self, loc_scale: tuple) -> tuple:
        loc, scale = loc_scale
        return loc, scale, self.rows(self.clamped(self.log_alpha.detach()).exp(), loc.shape[:-1])

    def _load_from_state_dict(self, state, prefix, local_metadata, strict, missing, unexpected, errors):
        """A policy saved before the temperature was the actor's (it was the loss's until 0.10.0) loads
        with its initial value: evaluation reads the deterministic mode, which never uses it."""
        if prefix + "log_alpha" not in state:
            return
        super()._load_from_state_dict(state, prefix, local_metadata, strict, missing, unexpected, errors)


class TemperedTanhNormal(TanhNormal):
    """TorchRL's ``TanhNormal`` whose log-probabilities come multiplied by a temperature (``temperature``,
    one per row: its member's, ``MemberTemperature``). TorchRL's SAC-family losses multiply their one
    temperature into the actor's log-probabilities at every use (the actor loss, the target, the entropy);
    held at 1 (``member_temperature_loss``), the product is each member's own temperature times its
    log-probability, whatever the shape at the call site. Sampling and the deterministic mode are
    ``TanhNormal``'s."""

    def __init__(self, loc, scale, temperature, **kwargs):
        super().__init__(loc, scale, **kwargs)
        self.temperature = temperature

    def log_prob(self, value, **kwargs):
        return super().log_prob(value, **kwargs) * self.temperature

    def rsample_and_log_prob(self, sample_shape=()):
        sample, log_prob = super().rsample_and_log_prob(sample_shape)
        return sample, log_prob * self.temperature

    def sample_and_log_prob(self, sample_shape=()):
        sample, log_prob = super().sample_and_log_prob(sample_shape)
        return sample, log_prob * self.temperature


def tanh_normal_actor(
    hidden: list, obs_dim: int, action_spec, members: int = 1, temperature: MemberTemperature | None = None
) -> ProbabilisticActor:
    """The SAC family's tanh-normal actor (``TemperedTanhNormal``, each member's ``temperature`` a module
    of it); its deterministic mode (evaluation, export) is tanh of the mean, with the deterministic
    actor's interface."""
    net = nn.Sequential(  # (the temperature last: the networks' state-dict keys are those of 0.9.0 and earlier)
        StackedMLP(members, obs_dim, 2 * action_spec.shape[-1], list(hidden)),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4),
        temperature or MemberTemperature(members, 1.0),
    )
    params = TensorDictModule(net, in_keys=[OBS_KEY], out_keys=["loc", "scale", "temperature"])
    return ProbabilisticActor(
        params,
        in_keys=["loc", "scale", "temperature"],
        spec=action_spec,
        distribution_class=TemperedTanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        default_interaction_type=InteractionType.RANDOM,
        return_log_prob=False,
    )


class Algorithm:
    """One algorithm of the registry, bound to an ``AgentConfig`` (``self.cfg``). A subclass sets the class
    attributes and ``make_loss``; the rest has defaults that fit the TorchRL actor-critic losses.

    - ``stochastic``: its actor samples (it explores by itself: no exploration noise module);
    - ``population``: its members can share one batch (False where TorchRL's loss mixes the members' rows,
      as CrossQ's batch-renormalised critics do);
    - ``critic_losses``: the output keys of the loss stepped on every update (``loss_actor`` joins every
      ``actor_delay()`` updates);
    - ``critic_params``: the loss's attribute holding the critics' parameters; TorchRL stacks several
      critics in front ([critics, P, ...]: the member axis 1) when ``stacked_critics``;
    - ``targets``: the loss has target networks (a Polyak update every actor step);
    - ``compiles``: its update may run under ``torch.compile`` (``agent.compile``); False: always eagerly."""

    name: ClassVar[str]
    stochastic: ClassVar[bool] = False
    population: ClassVar[bool] = True
    critic_losses: ClassVar[tuple] = ("loss_value",)
    critic_params: ClassVar[str] = "value_network_params"
    stacked_critics: ClassVar[bool] = False
    targets: ClassVar[bool] = True
    compiles: ClassVar[bool] = True
    why_not_population: ClassVar[str] = ""
    unclipped: ClassVar[tuple] = ()  # parameter groups whose gradients are not clipped (``agent.grad_clip``)

    def __init__(self, agent_cfg):
        self.cfg = agent_cfg

    # ------------------------------------------------------------ what the trainer asks
    def check(self, members: int) -> None:
        """Refuse what this algorithm cannot train (a population)."""
        if members > 1 and not self.population:
            raise ValueError(f"agent.algo={self.name}: {self.why_not_population} (train {self.name} runs alone)")

    def actor_delay(self) -> int:
        """Updates between two actor (and target) steps."""
        return 1

    def make_actor(self, obs_dim: int, action_spec, members: int = 1):
        maker = tanh_normal_actor if self.stochastic else deterministic_actor
        return maker(self.cfg.actor_hidden, obs_dim, action_spec, members)

    critic_outputs: ClassVar[int] = 1  # values per (state, action): 1, or a distribution's atoms (TQC)

    def critic_net(self, in_dim: int, members: int) -> nn.Module:
        return StackedMLP(members, in_dim, self.critic_outputs, list(self.cfg.critic_hidden), self.cfg.critic_norm)

    def make_critic(self, obs_dim: int, action_dim: int, members: int = 1) -> ValueOperator:
        """Q(observation, action)."""
        return ValueOperator(self.critic_net(obs_dim + action_dim, members), in_keys=[OBS_KEY, "action"])

    def make_loss(self, actor, critic, action_spec):
        """TorchRL's loss with ``reduction="none"`` (each member's mean is taken by the update)."""
        raise NotImplementedError

    def loss(self, actor, critic, action_spec):
        """``make_loss`` with its TD(0) value estimator at ``agent.gamma``."""
        loss = self.make_loss(actor, critic, action_spec)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=self.cfg.gamma)
        return loss

    def param_groups(self, loss) -> list[tuple[str, list, float]]:
        """The optimiser's groups: (name, [(parameter, member axis)], learning rate); one gradient-clipping
        norm per group and member."""
        axis = 1 if self.stacked_critics else 0
        groups = [
            ("actor", _params(loss.actor_network_params, 0), self.cfg.lr_actor),
            ("critic", _params(getattr(loss, self.critic_params), axis), self.cfg.lr_critic),
        ]
        return groups

    def critic_state(self, loss) -> dict:
        """The first critic's state (``make_critic``'s keys) as the loss holds it."""
        params = getattr(loss, self.critic_params)
        params = params[0] if self.stacked_critics else params
        return {k: v.detach().clone() for k, v in params.flatten_keys(".").items()}


def _params(td_params, axis: int) -> list:
    """(parameter, member axis) of a loss's parameter tensordict (its buffers left out)."""
    return [(t, axis) for t in td_params.flatten_keys(".").values() if t.requires_grad]


class SACFamily(Algorithm):
    """The SAC family (SAC, CrossQ, REDQ, TQC): a tanh-normal actor, several critics stacked by TorchRL, a
    learned entropy temperature per member. TorchRL's losses hold one temperature (``log_alpha``) for the
    whole batch; here it is held at 1 and each member's own (``MemberTemperature``, in the actor) scales
    its actor's log-probabilities (``TemperedTanhNormal``), and the temperature's loss is each member's
    (``member_temperature_loss``). A run alone is the same arithmetic with one member."""

    stochastic = True
    critic_losses = ("loss_qvalue", "loss_alpha")
    critic_params = "qvalue_network_params"
    stacked_critics = True
    unclipped = ("alpha",)
    loss_class: ClassVar[type]  # TorchRL's loss
    alpha_method: ClassVar[str] = "_alpha_loss"  # its method computing the temperature's loss from log-probs
    alpha_bounds: ClassVar[tuple] = (None, None)  # where the loss clamps its temperature (alpha, not log)

    def make_actor(self, obs_dim: int, action_spec, members: int = 1):
        lo, hi = (None if b is None else math.log(b) for b in self.alpha_bounds)
        temperature = MemberTemperature(members, float(self.cfg.alpha_init), (lo, hi))
        return tanh_normal_actor(self.cfg.actor_hidden, obs_dim, action_spec, members, temperature)

    def loss_kwargs(self) -> dict:
        """The loss's own settings beside ``sac_kwargs``."""
        return {}

    def make_loss(self, actor, critic, action_spec):
        cls = member_temperature_loss(self.loss_class, self.alpha_method)
        return cls(actor, critic, **self.sac_kwargs(action_spec), **self.loss_kwargs())

    def sac_kwargs(self, action_spec) -> dict:
        return {
            "num_qvalue_nets": int(self.cfg.num_critics),
            "alpha_init": 1.0,  # TorchRL's temperature, held at 1: each member's is in its actor
            "fixed_alpha": True,
            "target_entropy": "auto" if self.cfg.target_entropy is None else self.cfg.target_entropy,
            "action_spec": action_spec,
            "reduction": "none",
            "scalar_output_mode": "exclude",
        }

    def param_groups(self, loss) -> list[tuple[str, list, float]]:
        actor = loss.actor_network_params.flatten_keys(".").items()
        temperature = [(t, 0) for k, t in actor if k.endswith("log_alpha")]
        groups = super().param_groups(loss)
        groups[0] = (
            "actor",
            [(t, 0) for k, t in actor if t.requires_grad and not k.endswith("log_alpha")],
            groups[0][2],
        )
        return [*groups, ("alpha", temperature, self.cfg.lr_alpha)]


@cache
def member_temperature_loss(loss_class: type, alpha_method: str) -> type:
    """``loss_class`` (a TorchRL SAC-family loss) with each member's temperature: its method
    ``alpha_method`` (the temperature's loss from the actor's log-probabilities) replaced by
    ``MemberTemperatureLoss.member_alpha_loss``."""
    return type(f"Member{loss_class.__name__}", (MemberTemperatureLoss, loss_class), {alpha_method: _alpha_loss})


class MemberTemperatureLoss:
    """The temperature's loss of each member, -log_alpha x (log pi + target entropy) per row (TorchRL's
    SAC form), from the log-probabilities TorchRL computed (scaled by the member's temperature:
    ``TemperedTanhNormal``), with the member's log_alpha; REDQ's form, alpha x ..., where the loss
    clamps (``MemberTemperature.bounds``: a straight-through clamp, as TorchRL's REDQ)."""

    def member_alpha_loss(self, log_prob: torch.Tensor) -> torch.Tensor:
        if self.target_entropy is None:  # (as TorchRL's: no temperature loss without a target entropy)
            return torch.zeros_like(log_prob)
        temp = self.__dict__.get("_member_temperature")  # (found once; kept outside nn.Module's registry)
        if temp is None:
            temp = self.__dict__["_member_temperature"] = next(
                m for m in self.actor_network.modules() if isinstance(m, MemberTemperature)
            )
        rows = log_prob.shape[-1:]
        la = temp.rows(temp.log_alpha, rows)
        clamped = temp.clamped(la.detach())
        log_pi = log_prob.detach() / clamped.exp()  # (the member's own log-probability)
        if temp.bounds == (None, None):
            return -la * (log_pi + self.target_entropy)
        return -(la - la.detach() + clamped).exp() * (log_pi + self.target_entropy)


def _alpha_loss(self, log_prob, tensordict=None):
    loss = self.member_alpha_loss(log_prob)
    return loss if tensordict is None else self._reduce_loss(loss, tensordict=tensordict)
