# Your own events: .npy object arrays of (T, 4) [gap, v, rel, v_lead] (as written by
# `python -m eco_torchrl.data extract`) or MATLAB cells; a seeded random split.
#   python train.py data=files 'data.files=[/path/a.npy,/path/b.npy]'
source: files
files: []
split: random
train_ratio: 0.7
split_seed: 0
val_fraction: 0.1
min_length: 20
