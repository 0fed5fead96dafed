"""Benchmarks (wall times and ratios measured in one run; never timed unit tests).

    python -m eco_torchrl.bench idm   [hydra overrides]   IDM simulation + all metrics on the test split
    python -m eco_torchrl.bench env   [hydra overrides]   env vehicle-steps/s vs a per-event Python loop
    python -m eco_torchrl.bench train [hydra overrides]   DDPG updates/s and frames/s, projected training time
    python -m eco_torchrl.bench all

Defaults to data=ngsim when the real data is found, else the synthetic events.
"""

from __future__ import annotations

import os
import sys
import time

import torch


def _cfg(name: str, overrides: list[str]):
    from .config import compose
    from .data.loaders import ENV_VAR

    if not any(o.startswith("data=") for o in overrides):
        d = os.environ.get(ENV_VAR) or "../shared/data/ngsim"
        if os.path.isfile(os.path.join(d, "zhu2020_testSet.mat")):
            overrides = ["data=ngsim", *overrides]
    return compose(name, overrides)


def bench_idm(overrides: list[str]) -> dict:
    from .data import build_splits
    from .evaluation import idm_trajectories, metrics_of
    from .physics import IDMParams

    cfg = _cfg("evaluate", overrides)
    es = build_splits(cfg.data).test
    p = IDMParams(**cfg.idm)
    idm_trajectories(es, p, cfg.env)  # warm-up
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        m = metrics_of(idm_trajectories(es, p, cfg.env), cfg.env)
        times.append(time.perf_counter() - t0)
    best = min(times)
    print(f"data: {es.source}, {len(es)} test events, {es.n_steps} steps, torch threads {torch.get_num_threads()}")
    print(f"IDM simulation + all metrics: best {best:.3f} s, median {sorted(times)[2]:.3f} s of 5 (goal < 0.5 s)")
    print(f"  (collisions {m['collisions']}, fuel mean {m['fuel_mean']:.3f} mL/s)")
    return {"idm_metrics_s": best}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        print(__doc__)
        return 2
    what, rest = argv[0], argv[1:]
    torch.set_flush_denormal(True)
    table = {"idm": bench_idm}
    try:
        from . import bench_env  # noqa: F401

        table["env"] = bench_env.bench_env
        table["train"] = bench_env.bench_train
    except ImportError:
        pass
    if what == "all":
        for k in table:
            print(f"=== bench {k}")
            table[k](rest)
        return 0
    if what not in table:
        print(f"unknown benchmark '{what}' (choose {', '.join(table)} or all)")
        return 2
    table[what](rest)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
