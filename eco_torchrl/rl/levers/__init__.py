"""Levers: plug-ins around the learner, in the manner of BenchMARL's experiment callbacks. A lever changes
what the learner is fed or what it minimises, never the loop: the trainer calls the hooks of every lever
the config turns on and names none of them.

A lever is a module of this package that defines ``build(run: Run) -> Lever | None`` (None: the config
leaves it off). Its hooks, all optional (``Lever``'s defaults do nothing):

- ``before_training(run)``: once, before the first batch of a run that starts from frame 0 (not on a
  resume), e.g. pretraining the actor;
- ``on_samples(samples, fraction)``: the replay samples of a batch's updates, [members, updates, batch],
  before the updates (returns what they train on), e.g. mixing in demonstrations;
- ``loss_terms(fraction, step_actor)``: extra terms of one update, ``(name, fn, inputs)`` as
  ``update.Update`` takes them (their random draws made here, outside the compiled step), e.g. a BC term.

``fraction`` is the run's training fraction (frames / frame budget), the one value every schedule reads.
Adding a lever is one module here (docs/algorithms.md, "Levers"); ``demonstrations`` is the one shipped:
learning from the oracle's plans (BC pretraining, the TD3+BC term, DDPGfD-style replay demonstrations)."""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from functools import cache
from pathlib import Path


@dataclass
class Run:
    """What a lever may read of the run it joins: the typed config (``cfg``), the data splits, the agent
    (``builders.Agent``), the observation normalisation (``loc``, ``scale``), each member's reward config,
    the device."""

    cfg: object
    splits: object
    agent: object
    loc: object
    scale: object
    rewards: list
    device: object = "cpu"


class Lever:
    """The hooks of a lever (docs above); a lever overrides those it needs."""

    name = "lever"

    def before_training(self, run: Run) -> None:
        return None

    def on_samples(self, samples, fraction: float):
        return samples

    def loss_terms(self, fraction: float, step_actor: bool) -> tuple:
        return ()


@cache
def names() -> tuple[str, ...]:
    """Every lever module of this package."""
    return tuple(sorted(m.name for m in pkgutil.iter_modules([str(Path(__file__).parent)]) if m.name[0] != "_"))


def make_levers(run: Run) -> list[Lever]:
    """The levers the config of ``run`` turns on, in name order."""
    built = (importlib.import_module(f"{__name__}.{n}").build(run) for n in names())
    return [lever for lever in built if lever is not None]
