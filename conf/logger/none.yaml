# Every default lives in its dataclass (eco_torchrl/params.py: LoggerConfig); this file sets only what differs from it.
backend: none
