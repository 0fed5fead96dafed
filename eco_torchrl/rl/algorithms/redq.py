"""REDQ (TorchRL ``REDQLoss``, Chen et al. 2021): an ensemble of ``agent.num_critics`` critics (10 in
conf/agent/redq.yaml), the target a minimum over a random subset of ``agent.critic_subsample`` of them,
run at a higher update-to-data ratio (``agent.updates_per_batch``)."""

from torchrl.objectives import REDQLoss

from .base import SACFamily


class REDQ(SACFamily):
    name = "redq"
    loss_class = REDQLoss
    alpha_method = "_loss_alpha"
    alpha_bounds = (0.1, 10.0)  # REDQLoss's own min_alpha, max_alpha

    def loss_kwargs(self) -> dict:
        return {"sub_sample_len": int(self.cfg.critic_subsample), "loss_function": "l2", "delay_qvalue": True}


ALGORITHM = REDQ
