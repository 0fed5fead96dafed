backend: csv
project: eco_torchrl
mode: offline
progress: true
