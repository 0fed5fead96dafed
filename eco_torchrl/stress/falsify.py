"""Falsification: a seeded, batched search over a family's parameters for avoidable collisions.

Each generation (``falsify.popsize`` candidates in the unit cube, CMA-ES from the ``cmaes``
package or uniform random search) runs as one env batch.  Objective, minimised: at the step k*
of the scenario's collision (or else of its smallest gap), take t0 = the last lead jump at or
before k* (else 0); if a follower braking at the emergency bound from the model's state at t0
keeps gap >= 0, the score is the model's gap at k* (negative = an avoidable collision, found),
otherwise the situation was not the policy's to avoid and the score is ``UNAVOIDABLE``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from ..data import from_arrays
from ..data.loaders import load_npz, save_events
from ..data.scenarios import FAMILIES, build_arrays
from ..env.rollout import classify
from ..physics.avoidability import (
    emergency_brake_min_gap,
    first_collision_step,
    last_exogenous_step,
)
from ..physics.metrics import valid_mask
from .suite import Controller, family_seed, header, write_result

UNAVOIDABLE = 100.0  # score of a scenario whose critical state full braking cannot save


def objective(traj: dict, es, env_cfg) -> tuple[np.ndarray, dict]:
    """Per-scenario score [n] (lower = closer to an avoidable collision) and what it saw."""
    gap, length = traj["gap"], traj["length"]
    T = gap.shape[1]
    k = first_collision_step(gap, length)
    collided = k >= 0
    valid = valid_mask(length, T)
    k_min = gap.masked_fill(~valid, float("inf")).argmin(dim=1)
    k = torch.where(collided, k, k_min)
    t0 = last_exogenous_step(es.td["lead_jump"], k)
    s = lambda x: x.gather(1, t0[:, None]).squeeze(1)  # noqa: E731
    brake = emergency_brake_min_gap(
        s(traj["v"]),
        s(gap),
        s(traj["rel"]),
        t0,
        es.td["v_lead"],
        es.td["lead_jump"],
        es.length,
        float(env_cfg.a_emergency),
        float(env_cfg.dt),
        str(env_cfg.gap_update),
    )
    g_k = gap.gather(1, k[:, None]).squeeze(1).double()
    score = torch.where(brake >= 0, g_k, torch.full_like(g_k, UNAVOIDABLE))
    return score.numpy(), {"collided": collided.numpy(), "avoidable": (collided & (brake >= 0)).numpy()}


def _optimizer(method: str, dim: int, popsize: int, sigma: float, seed: int):
    if method == "cmaes":
        from cmaes import CMA  # optional: the calibrate/stress extra (cmaes)

        return CMA(
            mean=np.full(dim, 0.5),
            sigma=sigma,
            bounds=np.tile([0.0, 1.0], (dim, 1)),
            seed=seed,
            population_size=popsize,
        )
    return None  # random search


def falsify_family(name: str, cfg, policy: Controller, safety, log=print) -> dict:
    fam = FAMILIES[name]
    fc = cfg.falsify
    seed = family_seed(cfg.seed, name)
    rng = np.random.default_rng(seed)
    opt = _optimizer(fc.method, fam.dim, int(fc.popsize), float(fc.sigma), int(rng.integers(2**31)))
    best: list[tuple[float, int, np.ndarray, np.ndarray, bool]] = []  # (score, order, theta, event, avoidable)
    n_eval = n_col = n_av = 0
    dt, a_em = float(cfg.env.dt), float(cfg.env.a_emergency)
    for g in range(int(fc.generations)):
        X = np.stack([opt.ask() for _ in range(opt.population_size)]) if opt else rng.random((int(fc.popsize), fam.dim))
        arrays = build_arrays(fam, X, dt, a_em, seed + [2, g])
        es = from_arrays(arrays, [f"stress:{name}/falsify/g{g}[{i}]" for i in range(len(arrays))], f"falsify:{name}")
        traj = policy.trajectories(es, cfg.env, cfg.reward, safety)
        score, info = objective(traj, es, cfg.env)
        if opt:
            opt.tell([(X[i], float(score[i])) for i in range(len(X))])
        n_eval += len(X)
        n_col += int(info["collided"].sum())
        n_av += int(info["avoidable"].sum())
        for i in np.argsort(score, kind="stable")[: int(fc.worst)]:
            best.append((float(score[i]), n_eval + int(i), X[i], arrays[i], bool(info["avoidable"][i])))
        best = sorted(best, key=lambda b: (b[0], b[1]))[: int(fc.worst)]
        log(
            f"[stress] falsify {name:12s} gen {g + 1:3d}/{fc.generations}: best score {score.min():8.3f} m "
            f"(overall {best[0][0]:8.3f}), avoidable collisions so far {n_av} of {n_eval}"
        )
    return {"family": name, "evaluated": n_eval, "collisions": n_col, "avoidable_collisions": n_av, "best": best}


def reproduce(path: Path, cfg, policy: Controller, safety) -> list[bool]:
    """Reload a written case file through ``from_arrays`` and run it again: did each avoidable
    collision happen again (and still count as avoidable)?"""
    arrays, names = load_npz(path)
    es = from_arrays(arrays, names, f"files:{path.name}")
    traj = policy.trajectories(es, cfg.env, cfg.reward, safety)
    return classify(traj, es, cfg.env)["avoidable"].tolist()


def run_falsify(cfg, policy: Controller, safety, out: Path, log=print) -> dict:
    result = header(cfg, policy, safety)
    result.update(
        mode="falsify",
        method=str(cfg.falsify.method),
        generations=int(cfg.falsify.generations),
        popsize=int(cfg.falsify.popsize),
        families={},
    )
    all_arrays, all_names = [], []
    t_all = time.perf_counter()
    for name in cfg.falsify.families:
        r = falsify_family(name, cfg, policy, safety, log)
        fam = FAMILIES[name]
        cases, arrays, names = [], [], []
        for rank, (score, _, theta, ev, avoidable) in enumerate(r["best"]):
            cname = f"stress:{name}/worst{rank}"
            arrays.append(ev)
            names.append(cname)
            cases.append(
                {
                    "name": cname,
                    "score": score,
                    "avoidable_collision": avoidable,
                    "params": {p.name: float(p.map(np.array(theta[j]))) for j, p in enumerate(fam.params)},
                }
            )
        path = save_events(out / "worst_cases" / f"{name}.npz", arrays, names)
        again = reproduce(path, cfg, policy, safety)
        for c, a in zip(cases, again):
            c["reproduced"] = a == c["avoidable_collision"]
        all_arrays += arrays
        all_names += names
        result["families"][name] = {
            "evaluated": r["evaluated"],
            "collisions": r["collisions"],
            "avoidable_collisions": r["avoidable_collisions"],
            "worst_score": cases[0]["score"] if cases else None,
            "file": str(path),
            "worst": cases,
        }
        result["total"] = {
            k: sum(f[k] for f in result["families"].values())
            for k in ("evaluated", "collisions", "avoidable_collisions")
        }
        result["complete"] = False
        write_result(out, result)
    result["complete"] = True
    save_events(out / "worst_cases.npz", all_arrays, all_names)
    write_result(out, result)
    (out / "summary.md").write_text(summary_table(result))
    log(f"[stress] falsification: {result['total']['evaluated']} scenarios in {time.perf_counter() - t_all:.1f} s")
    return result


def summary_table(result: dict) -> str:
    lines = [
        f"Falsification ({result['method']}, {result['generations']} generations x {result['popsize']}): "
        f"policy {result['policy']}, safety {'on' if result['safety'] else 'off'}, seed {result['seed']}.",
        "",
        "| family | evaluated | collisions | avoidable collisions | worst score (m) | worst case reproduced |",
        "|---|---|---|---|---|---|",
    ]
    for name, f in result["families"].items():
        w = f["worst"][0] if f["worst"] else {}
        lines.append(
            f"| {name} | {f['evaluated']} | {f['collisions']} | {f['avoidable_collisions']} | "
            f"{f['worst_score']:.2f} | {w.get('reproduced', '-')} |"
        )
    return "\n".join(lines) + "\n"
