"""eco_torchrl: reinforcement-learning eco car-following on NGSIM I-80 with TorchRL."""

__version__ = "0.1.0"
DT = 0.1  # s, NGSIM sampling interval and simulation step
