# IDM calibrated here on the training events: python -m eco_torchrl.calibrate
# data: synthetic(n=600,seed=0), split random(ratio=0.7,seed=0), train 378 events; method cmaes; objective J train 4.86705, val 5.03616 (J = mean gap NRMSE + 1 x speed NRMSE + 10 x collided share; eco_torchrl/calibrate.py)
v0: 1.99326   # m/s
T: 0.477449   # s
a: 0.100044   # m/s^2
b: 2.34418   # m/s^2
delta: 1.04483
s0: 0.208896   # m
