# DDPG (TorchRL DDPGLoss + SoftUpdate), the paper's algorithm; sizes chosen with `python -m eco_torchrl.bench train`
# Every default lives in its dataclass (eco_torchrl/params.py: AgentConfig); this file sets only what differs from it.
