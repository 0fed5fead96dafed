"""TD3 (TorchRL ``TD3Loss``): twin critics (clipped double Q), target policy smoothing, delayed actor
updates (``agent.policy_delay``)."""

from torchrl.objectives import TD3Loss

from .base import Algorithm


class TD3(Algorithm):
    name = "td3"
    critic_losses = ("loss_qvalue",)
    critic_params = "qvalue_network_params"
    stacked_critics = True

    def actor_delay(self) -> int:
        return int(self.cfg.policy_delay)

    def make_loss(self, actor, critic, action_spec):
        a = self.cfg
        return TD3Loss(
            actor,
            critic,
            action_spec=action_spec,
            num_qvalue_nets=int(a.num_critics),
            policy_noise=a.policy_noise,
            noise_clip=a.noise_clip,
            loss_function="l2",
            delay_actor=True,
            delay_qvalue=True,
            reduction="none",
        )


ALGORITHM = TD3
