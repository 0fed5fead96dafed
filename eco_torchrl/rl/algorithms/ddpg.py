"""DDPG (TorchRL ``DDPGLoss``), the paper's algorithm: a deterministic actor, one critic, target copies
of both."""

from torchrl.objectives import DDPGLoss

from .base import Algorithm


class DDPG(Algorithm):
    name = "ddpg"

    def make_loss(self, actor, critic, action_spec):
        return DDPGLoss(actor, critic, delay_actor=True, delay_value=True, reduction="none")


ALGORITHM = DDPG
