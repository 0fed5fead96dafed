dt: 0.1
a_min: -2.0       # m/s^2 action bound (Zhu et al. 2020 code; its comments say +-3)
a_max: 2.0
a_emergency: -8.0 # m/s^2: full braking on dry asphalt, mu*g with mu ~ 0.8 (Treiber & Kesting 2013,
                  # "Traffic Flow Dynamics", ch. 15; SUMO's passenger emergencyDecel is 9). Only the
                  # safety filter brakes below a_min; the policy acts within [a_min, a_max].
v_min: 0.01       # m/s speed floor
gap_update: trapezoid  # paper: gap' = gap + dt*(rel+rel')/2 ; forward: gap' = gap + dt*rel' (the data files' convention)
fuel_a_min: -1.5  # m/s^2 VT-Micro validity clip (cubic terms explode outside)
fuel_a_max: 3.0
num_envs: 64      # events stepped as one batch in training
eval_batch: 1024  # batch for evaluation (walks every event exactly once)
