backend: wandb
project: eco_torchrl
mode: offline   # no network; upload later with `wandb sync <run dir>/wandb/offline-run-*`
progress: true
