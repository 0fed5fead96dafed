# IDM calibrated here on the training events: python -m eco_torchrl.calibrate data=ngsim hydra.run.dir=outputs/calibrate/ngsim_cmaes
# data: ngsim:/work/shared/data/ngsim, split paper, train 261 events; method cmaes; objective J train 0.31805, val 0.30571 (J = mean gap NRMSE + 1 x speed NRMSE + 10 x collided share; eco_torchrl/control/calibration.py)
v0: 33.3257   # m/s
T: 1.178   # s
a: 0.749647   # m/s^2
b: 0.111515   # m/s^2
delta: 2.0102
s0: 0.104798   # m
