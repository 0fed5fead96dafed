"""The stress suite (``suite``: scenario families through the batched env, collisions, their
avoidability, stalls, stress.json) and the search for avoidable collisions (``falsify``). The scenario
generators are data (``data/scenarios.py``); the command is ``python -m eco_torchrl.stress``."""
