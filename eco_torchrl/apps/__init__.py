"""The applications: one module per tool (train, evaluate, oracle, sumo, stress, calibrate, report,
figures, sweeps, data, fuel), the Hydra schema (``config``) and what every tool shares (``common``).
Only here is a config a DictConfig, an error an exit code, and a directory a run dir."""
