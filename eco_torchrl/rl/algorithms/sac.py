"""SAC (TorchRL ``SACLoss``): a tanh-normal actor, twin critics with target copies, automatic entropy
tuning (one temperature per member: ``base.SACFamily``)."""

from torchrl.objectives import SACLoss

from .base import SACFamily


class SAC(SACFamily):
    name = "sac"
    loss_class = SACLoss

    def loss_kwargs(self) -> dict:
        return {"loss_function": "l2", "delay_qvalue": True}


ALGORITHM = SAC
