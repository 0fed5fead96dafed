# Embedded default: deterministic synthetic events, no files needed.
# Every default lives in its dataclass (eco_torchrl/params.py: DataConfig); this file sets only what differs from it.
