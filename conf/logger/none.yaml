backend: none
project: eco_torchrl
mode: offline
progress: true
