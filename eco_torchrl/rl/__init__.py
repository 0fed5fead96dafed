"""Reinforcement learning over the batched env with TorchRL: the builders (env, networks, exploration,
losses, buffer, collector), checkpoints, the trainer, validation and model selection, and policy loading."""
