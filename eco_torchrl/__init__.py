"""eco_torchrl: reinforcement-learning eco car-following on NGSIM I-80 with TorchRL.

Each folder is one layer; a module imports only its own layer and those below (``tests/test_layers.py``,
``docs/architecture.md``). ``params.py`` (the typed settings) is the bottom; the entry points
(``python -m eco_torchrl.<tool>``) are the top."""

__version__ = "0.11.0"
DT = 0.1  # s, NGSIM sampling interval and simulation step

# the layers, lowest first: physics (pure tensor functions), data (events, loaders, scenario generators),
# env (the batched TorchRL env, the safety filter, rollouts), control (MPC, the oracle, the IDM fit), sumo
# (SUMO as a back end), rl (builders, checkpoints, trainer, validation, policy loading), evaluation (result
# rows, fuel models, tables), stress (the stress suite), report (summaries and figures), apps (one module
# per tool: config, errors, run dirs), bench (benchmarks)
LAYERS = (
    "physics",
    "data",
    "env",
    "control",
    "sumo",
    "vehicles",
    "rl",
    "evaluation",
    "stress",
    "report",
    "apps",
    "bench",
)
