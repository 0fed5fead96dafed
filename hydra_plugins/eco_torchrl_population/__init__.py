"""eco_torchrl's Hydra launcher plugin: ``hydra/launcher=population`` (population_launcher.py)."""
