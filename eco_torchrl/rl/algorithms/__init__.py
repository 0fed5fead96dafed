"""The algorithm registry: one module per algorithm, named as ``agent.algo`` (``ddpg.py``, ``td3.py``,
``sac.py``, ``crossq.py``, ``redq.py``, ``tqc.py``), each defining ``ALGORITHM``, a subclass of
``base.Algorithm`` that owns its TorchRL loss, its networks, its parameter groups and how a population
stacks it. Nothing outside this package branches on an algorithm's name.

Adding one is one module here and one YAML in ``conf/agent/`` (docs/algorithms.md). The names are read
from the files, without importing torch, so that the config check can list them."""

from __future__ import annotations

import importlib
import pkgutil
from functools import cache
from pathlib import Path

_NOT_ALGORITHMS = {"base"}


@cache
def names() -> tuple[str, ...]:
    """Every registered algorithm (``agent.algo``'s choices): this package's modules."""
    found = [m.name for m in pkgutil.iter_modules([str(Path(__file__).parent)])]
    return tuple(sorted(n for n in found if not n.startswith("_") and n not in _NOT_ALGORITHMS))


def algorithm_class(name: str):
    """The ``Algorithm`` subclass of ``agent.algo=name``."""
    if name not in names():
        raise ValueError(f"agent.algo must be one of {', '.join(names())}, got {name!r}")
    return importlib.import_module(f"{__name__}.{name}").ALGORITHM


def algorithm(agent_cfg):
    """The algorithm of an ``AgentConfig`` (``agent.algo``), bound to its settings."""
    return algorithm_class(agent_cfg.algo)(agent_cfg)
