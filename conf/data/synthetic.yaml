# Embedded default: deterministic synthetic events, no files needed.
source: synthetic
split: random
train_ratio: 0.7
split_seed: 0
val_fraction: 0.1
min_length: 20
n_events: 600
synthetic_seed: 0
