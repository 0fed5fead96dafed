"""CrossQ (TorchRL ``CrossQLoss``, Bhatt et al. 2024): SAC without target networks, the critics
batch-normalised (TorchRL's ``BatchRenorm1d`` after every hidden layer) and evaluated on the current and
the next states in one joint batch; delayed actor updates (``agent.policy_delay``)."""

import torch
from torch import nn
from torchrl.modules import BatchRenorm1d
from torchrl.objectives import CrossQLoss

from ..population import StackedLinear, StackedMLP
from .base import SACFamily


class RenormMLP(StackedMLP):
    """A ``StackedMLP`` of one member with ``BatchRenorm1d`` before each hidden ReLU: Linear, BRN, ReLU,
    ..., Linear (the layer indices differ from the plain MLP's)."""

    def __init__(self, in_features: int, out_features: int, num_cells: list, momentum: float, warmup: int):
        sizes = [in_features, *num_cells, out_features]
        layers = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(StackedLinear(1, a, b))
            if i < len(sizes) - 2:
                layers += [BatchRenorm1d(b, momentum=momentum, warmup_steps=warmup), nn.ReLU()]
        nn.Sequential.__init__(self, *layers)
        self.members = 1

    def forward(self, *inputs):
        """As ``StackedMLP``'s, on any leading dims: the batch-renorm layers normalise over all of them."""
        x = torch.cat(inputs, -1) if len(inputs) > 1 else inputs[0]
        lead = x.shape[:-1]
        x = x.reshape(-1, x.shape[-1])
        for m in self:
            x = m(x)
        return x.reshape(*lead, x.shape[-1])


class CrossQ(SACFamily):
    name = "crossq"
    loss_class = CrossQLoss
    alpha_method = "alpha_loss"
    population = False
    why_not_population = (
        "its batch-renormalised critics normalise over the joint batch of every row (current and next "
        "states), which in a population mixes the members"
    )
    targets = False
    # CrossQLoss switches its critics between train and eval mode inside the step (the batch-renorm layers'
    # statistics): compiled, the parameters drift from the eager update's by up to 2e-3 in four updates
    # (tests/test_algorithms.py measured it), so CrossQ's update runs eagerly
    compiles = False

    def actor_delay(self) -> int:
        return int(self.cfg.policy_delay)

    def critic_net(self, in_dim: int, members: int) -> nn.Module:
        if members != 1:  # (its joint batch of current and next states is not member-major)
            raise ValueError("agent.algo=crossq: its critics are built for a run alone")
        a = self.cfg
        if a.critic_norm:
            raise ValueError("agent.critic_norm: crossq's critics are batch-renormalised already (leave it false)")
        return RenormMLP(in_dim, 1, list(a.critic_hidden), a.renorm_momentum, int(a.renorm_warmup))

    def loss_kwargs(self) -> dict:
        return {"loss_function": "l2"}


ALGORITHM = CrossQ
