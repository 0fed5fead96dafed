# Your own events, (T, 4) [gap, v, rel, v_lead] each: .npz (pickle-free: values + offsets, as written
# by `python -m eco_torchrl.data extract`), .npy object arrays (need pickle) or MATLAB cells; a seeded
# random split (evaluate.py split=all: every event, no split).
#   python train.py data=files 'data.files=[/path/a.npz,/path/b.npz]'
# Every default lives in its dataclass (eco_torchrl/params.py: DataConfig); this file sets only what differs from it.
source: files
