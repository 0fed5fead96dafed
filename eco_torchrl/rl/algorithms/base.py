"""What an off-policy actor-critic algorithm is to the trainer (``Algorithm``), and the networks the
algorithms share: the deterministic tanh actor (DDPG, TD3), the tanh-normal actor (the SAC family) and
the critic Q(observation, action), each of ``members`` stacked members
(``population.StackedMLP``)."""

from __future__ import annotations

from typing import ClassVar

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


def tanh_normal_actor(hidden: list, obs_dim: int, action_spec, members: int = 1) -> ProbabilisticActor:
    """The SAC family's tanh-normal actor; its deterministic mode (evaluation, export) is tanh of the mean,
    with the deterministic actor's interface."""
    net = nn.Sequential(
        StackedMLP(members, obs_dim, 2 * action_spec.shape[-1], list(hidden)),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4),
    )
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[OBS_KEY], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        default_interaction_type=InteractionType.RANDOM,
        return_log_prob=False,
    )


class Algorithm:
    """One algorithm of the registry, bound to an ``AgentConfig`` (``self.cfg``). A subclass sets the class
    attributes and ``make_loss``; the rest has defaults that fit the TorchRL actor-critic losses.

    - ``stochastic``: its actor samples (it explores by itself: no exploration noise module);
    - ``population``: its members can share one batch (False where a parameter of TorchRL's loss, such as
      the SAC family's temperature, is one for the whole batch);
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
    learned entropy temperature (``log_alpha``: one parameter of TorchRL's loss for the whole batch, so
    its runs train alone)."""

    stochastic = True
    population = False
    why_not_population = (
        "its entropy temperature (log_alpha) is one parameter of TorchRL's loss, shared by every member: a "
        "population would couple them"
    )
    critic_losses = ("loss_qvalue", "loss_alpha")
    critic_params = "qvalue_network_params"
    stacked_critics = True

    def sac_kwargs(self, action_spec) -> dict:
        a = self.cfg
        return {
            "num_qvalue_nets": int(a.num_critics),
            "alpha_init": a.alpha_init,
            "target_entropy": "auto" if a.target_entropy is None else a.target_entropy,
            "action_spec": action_spec,
            "reduction": "none",
            "scalar_output_mode": "exclude",
        }

    def param_groups(self, loss) -> list[tuple[str, list, float]]:
        groups = super().param_groups(loss)
        if loss.log_alpha.requires_grad:
            groups.append(("alpha", [(loss.log_alpha, None)], self.cfg.lr_alpha))
        return groups
