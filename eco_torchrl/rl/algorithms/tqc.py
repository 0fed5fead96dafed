"""TQC (TorchRL ``TQCLoss``, Kuznetsov et al. 2020): ``agent.num_critics`` distributional critics of
``agent.quantiles`` atoms each; the target drops the top ``agent.drop_quantiles`` atoms per critic of the
pooled, sorted atoms (overestimation control)."""

from torchrl.objectives import TQCLoss

from .base import SACFamily


class TQC(SACFamily):
    name = "tqc"
    critic_losses = ("loss_qvalue", "loss_alpha")

    @property
    def critic_outputs(self) -> int:
        return int(self.cfg.quantiles)

    def make_loss(self, actor, critic, action_spec):
        return TQCLoss(
            actor,
            critic,
            top_quantiles_to_drop_per_net=int(self.cfg.drop_quantiles),
            delay_qvalue=True,
            **self.sac_kwargs(action_spec),
        )


ALGORITHM = TQC
