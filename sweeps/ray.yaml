# The seeds sweep on Ray (hydra-ray-launcher). With hydra.launcher.ray.init.address=null the launcher
# starts a local Ray instance itself; address=auto (or ray://host:10001) joins a running cluster:
#   python train.py -m --config-dir sweeps --config-name ray [hydra.launcher.ray.init.address=auto]
defaults:
  - seeds
  - override hydra/launcher: ray
  - _self_

threads: 1

hydra:
  launcher:
    ray:
      init:
        address: null     # null: start a local Ray instance
        num_cpus: 2       # of the local instance (ignored when joining a cluster)
        include_dashboard: false
      remote:
        num_cpus: 1       # CPUs reserved per job (ray.remote options)
