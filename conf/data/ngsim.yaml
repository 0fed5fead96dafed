# Real NGSIM I-80 events (never committed): directory from $ECO_TORCHRL_DATA,
# else ../shared/data/ngsim relative to the working directory.
# Every default lives in its dataclass (eco_torchrl/params.py: DataConfig); this file sets only what differs from it.
source: ngsim
dir: ${oc.env:ECO_TORCHRL_DATA,../shared/data/ngsim}
split: paper  # paper: test = 403 events of zhu2020_testSet.mat, train = 290 other unique | random
