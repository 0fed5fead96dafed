"""Evaluation results: Table-1 rows against the humans, fuel under several fuel models, metrics.json and table.md."""
