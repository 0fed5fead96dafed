"""Every stress family's ceiling: the fuel-optimal follower (the oracle, ``control/oracle``) on a sample of
the family's scenarios, so that the generalization report can say what share of the attainable saving each
controller reaches off I-80, beside its ratio to IDM.

Where no human drove there is no recorded end position to hold the oracle to. The rule here: the
oracle's follower must travel at least as far as IDM does behind the same safety filter on the same
scenario (IDM's distance stands for the human's in the oracle's end-position constraint; IDM's own
accelerations are its starting point). The plan is replayed through the env as on NGSIM, without the
filter: the oracle holds the filter's gap rule itself (a filter would act on the float32 rounding of a plan
that rides that rule, and an open-loop plan it slowed would then lag).

The reference of a share is the leader itself: a follower that copied its leader's speed would burn the
leader's fuel, so ``oracle_share`` = (F_leader - F_model) / (F_leader - F_oracle), with F each one's
VT-Micro fuel per km over the same scenarios (the share of the attainable saving, as on NGSIM the share of
the oracle's saving over the humans). IDM's share is its own row's: a controller beats IDM's share exactly
when it burns less than IDM on those scenarios.
"""

from __future__ import annotations

import dataclasses
import math
import time

import torch

from ..control.oracle.problem import OracleParams, Rules
from ..control.oracle.solve import solve
from ..control.oracle.trajectories import replay
from ..data import EventSet
from ..env.rollout import one_batch
from ..evaluation.fuel import per_event_energy
from .suite import Controller, summarise

FUEL_MODEL = "vt_micro"  # what the oracle minimises, and what every share is measured in


def with_reference_driver(es: EventSet, traj: dict) -> EventSet:
    """``es`` with the follower's recorded states (v, gap, rel) replaced by ``traj``'s (a reference driver's
    trajectories on ``es``, e.g. IDM's): the oracle's end-position rule and starting point then read them.
    A trajectory that ended early (a collision) holds speed 0 after its end (its distance: what it drove,
    and half a step to rest)."""
    td = es.td.clone()
    T = td["v"].shape[1]
    L = traj["length"].long()
    live = torch.arange(T)[None, :] < L[:, None]
    for k in ("v", "gap", "rel"):
        x = traj[k][:, :T].double()
        last = x.gather(1, (L - 1).clamp_min(0)[:, None])
        td[k] = torch.where(live, x, torch.zeros_like(x) if k == "v" else last)
    return dataclasses.replace(es, td=td)


def leader_trajectories(es: EventSet, dt: float) -> dict:
    """The leader's own motion as a follower's trajectory (v, accel, gap, length): what a car that copied
    its speed would do (the reference of ``oracle_share``)."""
    v = es.td["v_lead"].double()
    a = torch.zeros_like(v)
    a[:, :-1] = (v[:, 1:] - v[:, :-1]) / dt
    return {"v": v, "accel": a, "gap": torch.ones_like(v), "length": es.length}


def fuel_events(traj: dict, env_cfg) -> dict:
    """Per event: VT-Micro fuel (g) and km of ``traj`` (``evaluation.fuel.per_event_energy``)."""
    e = per_event_energy(traj, [FUEL_MODEL], env_cfg)[FUEL_MODEL]
    return {"amount": e["amount"], "km": e["km"]}


def per_km(e: dict) -> float:
    km = float(e["km"].sum())
    return float(e["amount"].sum()) / km if km > 0 else math.nan


def family_ceiling(
    es: EventSet, idm: Controller, env_cfg, reward_cfg, safety, p: OracleParams, log=print, name: str = ""
) -> dict:
    """The oracle on every scenario of ``es`` (IDM's distance behind the filter ``safety`` as the end rule,
    the filter's gap rule as its own), its plan replayed on the scenarios it solved within tolerance (a plan
    the solver did not finish may break the end rule or the gap rule: it is no ceiling): {"entry": its
    stress-suite entry, "fuel": per-event fuel, "leader_fuel" and "idm_fuel": the leader's and IDM's on the
    same scenarios, "solved": their indices in ``es``, "scenarios", "solve_s"}."""
    t0 = time.perf_counter()
    ref = idm.trajectories(es, env_cfg, reward_cfg, safety)
    rules = Rules.from_cfg(env_cfg, safety, p)
    sol = solve(with_reference_driver(es, ref), rules, p.solver, p.n_jobs, log=lambda m: None)
    solved = sol["converged"].bool().nonzero().flatten()
    log(
        f"[generalization] oracle ({p.solver}) on {name or 'a set'}: {len(es)} scenarios, {len(solved)} within "
        f"tolerance (the ceiling's), {time.perf_counter() - t0:.1f} s"
    )
    pick = lambda f: {x: v[solved] for x, v in f.items()}  # noqa: E731
    if len(solved):
        own = es.subset(solved.tolist())
        # (as on NGSIM: the plan keeps the gap rule itself)
        traj = replay(own, sol["accel"][solved], one_batch(env_cfg, len(own)), reward_cfg)
        entry, _ = summarise(traj, own, env_cfg)
        fuel = fuel_events(traj, env_cfg)
    else:  # nothing solved: no ceiling for this family (its figures nan, its shares nan)
        entry = dict.fromkeys(("scenarios", "collisions", "avoidable_collisions", "distance_km", "distance_lead_km"), 0)
        entry.update(distance_gap_vs_leader_pct=math.nan, emergency_brake_frac=math.nan)
        fuel = {"amount": torch.zeros(0, dtype=torch.float64), "km": torch.zeros(0, dtype=torch.float64)}
    return {
        "entry": entry,
        "fuel": fuel,
        "leader_fuel": pick(fuel_events(leader_trajectories(es, float(env_cfg.dt)), env_cfg)),
        "idm_fuel": pick(fuel_events(ref, env_cfg)),
        "solved": solved.tolist(),
        "scenarios": len(es),
        "solve_s": float(sol["solve_s"]),
    }


def on_solved(per_event: dict, c: dict) -> dict:
    """A model's per-event fuel (``fuel_events`` over the first ``c["scenarios"]`` scenarios) on the ceiling
    ``c``'s solved ones: what its share is measured over."""
    idx = torch.as_tensor(c["solved"], dtype=torch.long)
    return {x: v[idx] for x, v in per_event.items()}


def share(f_model: float, f_oracle: float, f_leader: float) -> float:
    """(F_leader - F_model) / (F_leader - F_oracle); nan when the oracle saves nothing over the leader."""
    gain = f_leader - f_oracle
    return (f_leader - f_model) / gain if gain > 0 else math.nan


def ceiling_row(c: dict) -> dict:
    """The family's ceiling as the report shows it: the oracle's and the leader's fuel per km, the oracle's
    over IDM's, IDM's share, the oracle's distance against IDM's (the end rule holds it >= 0) and the
    leader's, and its safety counts."""
    f_o, f_l, f_i = per_km(c["fuel"]), per_km(c["leader_fuel"]), per_km(c["idm_fuel"])
    e, km_i = c["entry"], float(c["idm_fuel"]["km"].sum())
    return {
        "scenarios": c["scenarios"],
        "within_tolerance": len(c["solved"]),
        "solved": list(c["solved"]),
        "oracle_fuel_per_km_g": f_o,
        "leader_fuel_per_km_g": f_l,
        "idm_fuel_per_km_g": f_i,
        "oracle_fuel_per_km_vs_idm": f_o / f_i if f_i > 0 else math.nan,
        "idm_oracle_share": share(f_i, f_o, f_l),
        "oracle_distance_vs_idm_pct": 100.0 * (float(c["fuel"]["km"].sum()) / km_i - 1.0) if km_i > 0 else math.nan,
        "oracle_distance_gap_vs_leader_pct": e["distance_gap_vs_leader_pct"],
        "oracle_emergency_brake_frac": e["emergency_brake_frac"],
        "oracle_collisions": e["collisions"],
        "oracle_avoidable_collisions": e["avoidable_collisions"],
        "solve_s": c["solve_s"],
    }


def pooled(ceilings: list[dict]) -> dict:
    """Several families' ceilings as one (their per-event figures concatenated; the solved scenarios'
    indices into the families' first scenarios concatenated in order)."""
    cat = lambda k: {x: torch.cat([c[k][x] for c in ceilings]) for x in ("amount", "km")}  # noqa: E731
    entries = [c["entry"] for c in ceilings]
    lead_km = sum(e["distance_lead_km"] for e in entries)
    dist = sum(e["distance_km"] for e in entries)
    entry = {
        "scenarios": sum(e["scenarios"] for e in entries),
        "distance_gap_vs_leader_pct": 100.0 * (dist - lead_km) / lead_km if lead_km > 0 else math.nan,
        "emergency_brake_frac": None,
        "collisions": sum(e["collisions"] for e in entries),
        "avoidable_collisions": sum(e["avoidable_collisions"] for e in entries),
    }
    return {
        "entry": entry,
        "fuel": cat("fuel"),
        "leader_fuel": cat("leader_fuel"),
        "idm_fuel": cat("idm_fuel"),
        "solved": [off + i for off, c in zip(_offsets(ceilings), ceilings) for i in c["solved"]],
        "scenarios": sum(c["scenarios"] for c in ceilings),
        "solve_s": sum(c["solve_s"] for c in ceilings),
    }


def _offsets(ceilings: list[dict]) -> list[int]:
    out, n = [], 0
    for c in ceilings:
        out.append(n)
        n += c["scenarios"]
    return out
