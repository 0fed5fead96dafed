# DDPG (TorchRL DDPGLoss + SoftUpdate), the paper's algorithm; sizes chosen with `python -m eco_torchrl.bench train`
algo: ddpg
actor_hidden: [64, 64]
critic_hidden: [64, 64]
lr_actor: 1.0e-4
lr_critic: 1.0e-3
lr_schedule: constant     # constant | linear | cosine (both learning rates, over the frame budget)
lr_end: 0.0               # final / initial learning rate when annealed
gamma: 0.99
tau: 0.005
batch_size: 256
buffer_size: 200000
frames_per_batch: 1280    # = env.num_envs (128) x 10 steps
updates_per_batch: 32     # update-to-data ratio 32/1280 = 0.025 (docs/training.md)
warmup_frames: 5120       # random actions before learning (a multiple of frames_per_batch)
noise: ou                 # ou | gaussian
sigma_init: 1.096         # m/s^2, standard deviation of the noise's stationary law (see ou_corr_time)
sigma_end: 0.0913         # m/s^2, after anneal_frac of the budget
ou_corr_time: 66.6        # s; the OU noise starts at 0 each episode, so within a 23 s event it reaches
                          # only ~0.5-0.8 of sigma: train/noise_std logs the spread really added
anneal_frac: 0.6          # of the frame budget
obs_norm: true            # ObservationNorm with the training events' mean/std
obs_gap_max: 100.0        # m: the observed gap is capped here (a range-limited sensor; the training events never
                          # exceed 88 m, so the policy never extrapolates in gap; .inf: no cap)
grad_clip: 10.0
compile: true             # torch.compile the loss (eager fallback with a warning)
export_actor: swa         # online | target | swa: the policy validated, selected and saved
                          # (target: the Polyak-averaged copy; swa: the actor averaged since swa_start)
swa_start: 0.5            # swa: from this fraction of the frame budget
swa_every: 8              # swa: updates between two additions to the average
validate_both: false      # also validate the other actor at each validation (a diagnostic)
