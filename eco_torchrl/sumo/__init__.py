"""SUMO integration: co-simulation of the recorded events (``cosim``, ``python -m eco_torchrl.sumo``)."""
