# IDM calibrated on NGSIM training events by a genetic algorithm (Zhu et al.)
# Every default lives in its dataclass (eco_torchrl/params.py: IDMParams); this file sets only what differs from it.
