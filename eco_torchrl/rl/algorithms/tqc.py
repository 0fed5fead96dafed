"""TQC (TorchRL ``TQCLoss``, Kuznetsov et al. 2020): ``agent.num_critics`` distributional critics of
``agent.quantiles`` atoms each; the target drops the top ``agent.drop_quantiles`` atoms per critic of the
pooled, sorted atoms (overestimation control)."""

from torchrl.objectives import TQCLoss

from .base import SACFamily


class TQC(SACFamily):
    name = "tqc"
    loss_class = TQCLoss

    @property
    def critic_outputs(self) -> int:
        return int(self.cfg.quantiles)

    def loss_kwargs(self) -> dict:
        return {"top_quantiles_to_drop_per_net": int(self.cfg.drop_quantiles), "delay_qvalue": True}


ALGORITHM = TQC
