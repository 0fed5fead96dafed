# IDM calibrated on NGSIM training events by a genetic algorithm (Zhu et al.)
v0: 35.8446   # m/s
T: 1.0542     # s
a: 0.8632     # m/s^2
b: 0.1965     # m/s^2
delta: 1.4654
s0: 1.4038    # m
