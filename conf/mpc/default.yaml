# The MPC of Zhu et al. (2020), github.com/MeixinZhu/Velocity_control MPC_acc.ipynb (eco_torchrl/control/mpc.py).
# python evaluate.py policy=mpc [mpc=eco]. Action bounds: env.a_min..env.a_max (theirs: +-3 m/s^2).
# Every default lives in its dataclass (eco_torchrl/params.py: MPCParams); this file sets only what differs from it.
