"""Train / validation / test splits chosen by config, and every event at once (``split=all``)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..params import EVAL_SPLITS
from .events import DataError, EventSet, concat
from .loaders import load_files, load_ngsim_dir
from .synthetic import generate


@dataclass
class Splits:
    train: EventSet
    val: EventSet
    test: EventSet
    data: str  # which data: "ngsim:<dir>" or "synthetic(...)"
    split: str  # "paper" or "random(ratio=..,seed=..)"

    def get(self, name: str) -> EventSet:
        if name == "all":
            return concat([self.train, self.val, self.test], source=self.data)
        if name not in EVAL_SPLITS:
            raise DataError(f"unknown split '{name}' (choose {', '.join(EVAL_SPLITS)})")
        return getattr(self, name)

    def describe(self) -> str:
        return (
            f"data={self.data} split={self.split}: "
            f"train {len(self.train)} / val {len(self.val)} / test {len(self.test)} events"
        )


def _perm(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(int(seed))
    return torch.randperm(n, generator=g)


def _split_off(es: EventSet, frac: float, seed: int, what: str) -> tuple[EventSet, EventSet]:
    """(rest, part) with ``part`` a seeded random ``frac`` of ``es``."""
    if not 0.0 <= frac < 1.0:
        raise DataError(f"{what} must be in [0, 1), got {frac}")
    n = len(es)
    k = int(round(frac * n))
    if frac > 0 and k == 0:
        k = 1
    if n - k < 1:
        raise DataError(f"{what}={frac} leaves an empty split of {n} events from {es.source}")
    p = _perm(n, seed)
    part = es.subset(p[:k]) if k else None
    return es.subset(p[k:]), part


@dataclass
class AllEvents:
    """Every event of the configured data, no split made (``split=all``): a file of one event works."""

    events: EventSet
    data: str
    split: str = "all"

    def get(self, name: str = "all") -> EventSet:
        if name != "all":
            raise DataError(f"split '{name}' needs build_splits (AllEvents only holds split=all)")
        return self.events

    def describe(self) -> str:
        return f"data={self.data} split=all: {len(self.events)} events"


def load_all(cfg) -> AllEvents:
    """Every event of the ``data`` config node: both NGSIM pools (the 693 unique events, whatever
    data.split says), all ``data.n_events`` synthetic events, or every event of ``data.files``."""
    if cfg.source == "ngsim":
        pools = load_ngsim_dir(cfg.dir, cfg.min_length)
        es = concat([pools["test"], pools["train"]], source=pools["test"].source)
    elif cfg.source == "synthetic":
        es = generate(cfg.n_events, cfg.synthetic_seed)
    else:  # files (data.source: checked with the config)
        es = load_files(list(cfg.files), cfg.min_length)
    return AllEvents(es, es.source)


def build_splits(cfg) -> Splits:
    """``cfg`` is the ``data`` config node (``eco_torchrl.params.DataConfig``, checked with the config)."""
    if cfg.source == "ngsim":
        pools = load_ngsim_dir(cfg.dir, cfg.min_length)
        if cfg.split == "paper":
            test, train_all, split = pools["test"], pools["train"], "paper"
        else:
            everything = concat([pools["test"], pools["train"]], source=pools["test"].source)
            train_all, test = _split_off(everything, 1.0 - cfg.train_ratio, cfg.split_seed, "data.train_ratio")
            split = f"random(ratio={cfg.train_ratio},seed={cfg.split_seed})"
    elif cfg.source == "synthetic":
        everything = generate(cfg.n_events, cfg.synthetic_seed)
        train_all, test = _split_off(everything, 1.0 - cfg.train_ratio, cfg.split_seed, "data.train_ratio")
        split = f"random(ratio={cfg.train_ratio},seed={cfg.split_seed})"
    else:  # files
        everything = load_files(list(cfg.files), cfg.min_length)
        train_all, test = _split_off(everything, 1.0 - cfg.train_ratio, cfg.split_seed, "data.train_ratio")
        split = f"random(ratio={cfg.train_ratio},seed={cfg.split_seed})"
    if test is None or len(test) == 0:
        raise DataError(f"empty test split ({split})")
    train, val = _split_off(train_all, cfg.val_fraction, cfg.split_seed + 1, "data.val_fraction")
    if val is None:
        raise DataError("data.val_fraction=0 gives an empty validation split; model selection needs one")
    return Splits(train, val, test, test.source, split)
