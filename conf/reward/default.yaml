# Defaults of eco_torchrl (see conf/reward/paper.yaml for the paper's exact reward and README for why).
# r = w_ttc*F_ttc + w_headway*F_headway + w_fuel*F_fuel + w_jerk*F_jerk - collision_penalty*collision
w_ttc: 1.0
w_headway: 1.0
w_fuel: 1.0
w_jerk: 1.0
ttc_threshold: 4.0      # F_ttc = ln(TTC/4) for 0 <= TTC <= 4, else 0
ttc_eps: 0.01           # TTC floor inside the log
headway_mu: 0.4579      # F_headway = lognormal pdf(h; mu, sigma), -1 for h <= 0; mu, sigma fitted to the
                        # training humans' headways (python -m eco_torchrl.data stats data=ngsim); paper 0.4226
headway_sigma: 0.43659  # Zhu et al. (2020) code; the training-events fit gives 0.4365 (the paper prints 0.5436)
headway_max: 4.0        # F_headway = -1 above this headway (s): falling-behind penalty (.inf = the paper)
fuel_scale: 5.0         # F_fuel = -VT-Micro fuel rate [mL/s] / fuel_scale
jerk_scale: 3600.0      # F_jerk = -jerk^2 / 3600
collision_penalty: 100.0
fuel_model: vt_micro      # fuel model of F_fuel: vt_micro | phemlight5 (SUMO's data; its rate is rescaled to VT-Micro's human mean)
w_far: 2.0              # catch-up term: w_far * -log(1 + [gap - far_gap0 - headway_max*v]_+ / far_scale) (0: off)
far_gap0: 10.0          # m, standstill allowance of the catch-up term
far_scale: 50.0         # m
