# Real NGSIM I-80 events (never committed): directory from $ECO_TORCHRL_DATA,
# else ../shared/data/ngsim relative to the working directory.
source: ngsim
dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
split: paper  # paper: test = 403 events of zhu2020_testSet.mat, train = 290 other unique | random
train_ratio: 0.7  # split=random only
split_seed: 0
val_fraction: 0.1  # of train, for model selection (never the test set)
min_length: 20
