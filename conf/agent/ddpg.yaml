# DDPG (TorchRL DDPGLoss + SoftUpdate); sizes chosen with `python -m eco_torchrl.bench train`
actor_hidden: [64, 64]
critic_hidden: [64, 64]
lr_actor: 1.0e-4
lr_critic: 1.0e-3
gamma: 0.99
tau: 0.005
batch_size: 256
buffer_size: 200000
frames_per_batch: 640     # = env.num_envs x 10 steps
updates_per_batch: 32     # update-to-data ratio 32/640 = 0.05
warmup_frames: 5120       # random actions before learning (a multiple of frames_per_batch)
noise: ou                 # ou | gaussian
sigma_init: 0.6           # m/s^2
sigma_end: 0.05
anneal_frac: 0.6          # of the frame budget
obs_norm: true            # ObservationNorm with the training events' mean/std
grad_clip: 10.0
