"""Training distributions as config (``data.mixture``): the configured data's training events, the
embedded synthetic HDM set and the stress generators' families, each with a weight and its own seed,
as one event set with a per-event sampling weight that the batched env draws from at every reset."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..params import MixtureComponent
from .events import EventSet, concat
from .scenarios import scenario_set
from .synthetic import generate


@dataclass
class Mixture:
    """The training events of every component in one set; ``weights`` [N] each event's chance at a
    reset (component weight / its size, normalised), ``component`` [N] the component index of each event,
    ``labels`` one name per component."""

    events: EventSet
    weights: torch.Tensor
    component: torch.Tensor
    labels: list

    def describe(self) -> str:
        share = [float(self.weights[self.component == i].sum()) for i in range(len(self.labels))]
        return ", ".join(
            f"{lab} {int((self.component == i).sum())} events x {s:.2f}"
            for i, (lab, s) in enumerate(zip(self.labels, share))
        )


def stress_component(c: MixtureComponent, dt: float, a_emergency: float) -> EventSet:
    """``c.n`` scenarios of each of ``c.families`` at ``c.seed`` (a training seed), each cut to ``c.max_s``."""
    return scenario_set(c.families, c.n, c.seed, dt, a_emergency, c.max_s, tag="train_stress")[0]


def build_mixture(components, train: EventSet, dt: float, a_emergency: float) -> Mixture:
    """The mixture of ``components`` (``MixtureComponent``s, checked with the config) around ``train``, the configured
    data's training events (what ``kind: data`` stands for)."""
    sets, labels = [], []
    for c in components:
        if c.kind == "data":
            sets.append(train)
            labels.append(f"data({train.source})")
        elif c.kind == "synthetic":
            sets.append(generate(int(c.n), int(c.seed), dt=dt))
            labels.append(f"synthetic(n={c.n}, seed={c.seed})")
        else:
            sets.append(stress_component(c, dt, a_emergency))
            labels.append(f"stress({'+'.join(c.families)}, n={c.n}, seed={c.seed})")
    if not sets:
        raise ValueError("data.mixture: no component given")
    w = torch.cat(
        [torch.full((len(s),), float(c.weight) / len(s), dtype=torch.float64) for s, c in zip(sets, components)]
    )
    comp = torch.cat([torch.full((len(s),), i, dtype=torch.long) for i, s in enumerate(sets)])
    return Mixture(concat(sets, source="mixture"), w / w.sum(), comp, labels)
