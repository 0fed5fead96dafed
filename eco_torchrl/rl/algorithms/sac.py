"""SAC (TorchRL ``SACLoss``): a tanh-normal actor, twin critics with target copies, automatic entropy
tuning."""

from torchrl.objectives import SACLoss

from .base import SACFamily


class SAC(SACFamily):
    name = "sac"

    def make_loss(self, actor, critic, action_spec):
        return SACLoss(actor, critic, loss_function="l2", delay_qvalue=True, **self.sac_kwargs(action_spec))


ALGORITHM = SAC
