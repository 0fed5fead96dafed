"""Runs summarised (``runs``: rows, groups over seeds, summary.md/csv), their trade-offs (``tradeoff``) and
the paper's figures (``figures``); the commands are ``python -m eco_torchrl.report [figures]`` (``apps/``)."""
