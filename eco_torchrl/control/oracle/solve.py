"""The oracle's plans for a set of events: solved by IPOPT per event (resumable from a cache of
per-event results) or by torch for all at once, checked against its rules, compared across solvers."""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np
import torch

from ...physics.fuel import vt_micro_fuel_rate
from ...physics.metrics import step_masks
from . import trajectories as tj
from .problem import Rules, check_trajectories, event_problems
from .torch_solver import solve_batch


def say(msg: str) -> None:
    print(msg, flush=True)  # progress shows at once in a log file too


HARD = ("accel_bounds", "replay_deviation", "speed_floor", "jerk", "collision", "end_position_m")
# what a per-event result depends on (not n_jobs, compare_events, check_tol): the resume key
_SOLVER_KEYS = {"ipopt": ("max_iter", "tol"), "torch": ("torch_outer", "torch_inner", "torch_rho", "torch_coarse")}
STRING_NLP_VERSION = 2  # casadi_solver._drivers: raise it when its formulation changes
_PROBLEM_KEYS = ("gap_rule", "s0", "h_min", "jerk_max", "end_margin_m", "slack_penalty", "fuel_blend")


def fingerprint(rules: Rules, solver: str) -> str:
    d = {k: v for k, v in asdict(rules).items() if k not in ("p", "end_dist")}  # (end_dist: in each problem's digest)
    d.update({k: getattr(rules.p, k) for k in _PROBLEM_KEYS + _SOLVER_KEYS[solver]})
    d["solver"] = solver
    if rules.p.objective != "vt_micro":  # (absent for VT-Micro: the keys of earlier results stay valid)
        d["objective"] = rules.p.objective
    if rules.behind is not None:  # the string's NLP: its formulation's version (a per-event result of another is stale)
        d["string_nlp"] = STRING_NLP_VERSION
    return json.dumps(d, sort_keys=True, default=str)


def problem_digest(pb) -> str:
    """A digest of one event's problem data (its start, leader, end target, starting point): a cached
    result is reused only for the same problem, not for another event that has the same name."""
    h = hashlib.sha256()
    for f in fields(pb):
        if f.name in ("index", "name"):
            continue
        x = getattr(pb, f.name)
        h.update(f.name.encode())
        h.update(b"-" if x is None else np.ascontiguousarray(np.asarray(x, dtype=np.float64)).tobytes())
    return h.hexdigest()


def event_fuel_ml(traj: dict, rules: Rules) -> torch.Tensor:
    """[N] exact fuel (mL) of each event of a replayed trajectory, as the metrics count it."""
    _, step_m, _ = step_masks(traj["length"], traj["v"].shape[1])
    f = vt_micro_fuel_rate(traj["v"].double(), traj["accel"].double(), rules.fuel_a_min, rules.fuel_a_max)
    return (f * step_m).sum(1) * rules.dt


def _pad(results: list[dict], N: int, T: int, key: str = "accel") -> torch.Tensor:
    A = torch.zeros(N, T, dtype=torch.float64)
    for r in results:
        a = torch.as_tensor(r[key], dtype=torch.float64)
        A[r["index"], : a.numel()] = a
    return A


def solve_ipopt(problems, rules: Rules, n_jobs: int, cache: Path | None, log=say) -> list[dict]:
    """IPOPT over the events (joblib); per-event results go to ``cache`` as they finish, and an
    interrupted run started again on the same run dir reuses them."""
    from .casadi_solver import solve_events  # optional: the oracle extra (casadi)

    log = log or (lambda *_: None)
    key = fingerprint(rules, "ipopt")
    done: dict[int, dict] = {}
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        for f in cache.glob("*.pt"):
            r = torch.load(f, weights_only=True)
            i = r["index"]
            same = i < len(problems) and r["name"] == problems[i].name
            if r.get("key") == key and same and r.get("digest") == problem_digest(problems[i]):
                done[i] = r
        if done:
            log(f"[oracle] resuming: {len(done)} of {len(problems)} events already solved in {cache}")
    todo = [pb for pb in problems if pb.index not in done]
    t0, n = time.perf_counter(), [len(done), 0]

    def on_result(r):
        if cache is not None:
            rr = dict(r, key=key, **{k: torch.as_tensor(x) for k, x in r.items() if k.endswith("accel")})
            rr["digest"] = problem_digest(problems[r["index"]])
            tmp = cache / f"{r['index']:05d}.tmp"
            torch.save(rr, tmp)
            tmp.replace(cache / f"{r['index']:05d}.pt")
        n[0] += 1
        n[1] += not r["converged"]
        if n[0] % 20 == 0 or n[0] == len(problems):
            el = time.perf_counter() - t0
            log(f"[oracle] ipopt {n[0]}/{len(problems)} events, {el:.1f} s, not converged {n[1]}")

    new = solve_events(todo, rules, n_jobs, on_result) if todo else []
    return sorted(list(done.values()) + new, key=lambda r: r["index"])


def solve(es, rules: Rules, solver: str, n_jobs: int, cache: Path | None = None, log=say) -> dict:
    """Plan ``accel`` [N, T], per-event ``converged``/``iterations``/``status``/``relaxed_max_m``, time."""
    t0 = time.perf_counter()
    N, T = es.td["v"].shape
    if solver == "ipopt":
        res = solve_ipopt(event_problems(es, rules), rules, n_jobs, cache, log)
        out = {
            "accel": _pad(res, N, T),
            "converged": torch.tensor([r["converged"] for r in res]),
            "events_reused": sum("key" in r for r in res),  # loaded from events/ (new ones carry no key)
            "event_solve_s_sum": float(sum(float(r["solve_s"]) for r in res)),
            "iterations": [r["iterations"] for r in res],
            "status": [r["status"] for r in res],
            "relaxed_max_m": torch.tensor([max(r["relaxed_max_m"], 0.0) for r in res]),
            "relaxed_steps": [r["relaxed_steps"] for r in res],
        }
        if rules.behind is not None:  # the string's oracle: also the car-alone optimum it started from
            out["accel_alone"] = _pad(res, N, T, "alone_accel")
            out["alone_converged"] = torch.tensor([r["alone_converged"] for r in res])
            out["behind_lag_m"] = torch.tensor([max(r["behind_lag_max_m"], 0.0) for r in res])
    else:
        if rules.behind is not None:
            raise ValueError(
                "the string's oracle (drivers behind) is solved by IPOPT only: the torch solver drives the car alone"
            )

        r = solve_batch(es, rules, log=log)
        conv = r["max_violation"] <= rules.p.check_tol
        iters = rules.p.torch_outer * rules.p.torch_inner * (1 + (rules.p.torch_coarse > 1))  # at most
        out = {
            "accel": r["accel"],
            "converged": conv,
            "iterations": [iters] * N,
            "status": ["feasible" if c else "violated" for c in conv.tolist()],
            "relaxed_max_m": r["relaxed_max_m"],
            "relaxed_steps": None,
        }
    out["solve_s"] = time.perf_counter() - t0
    return out


def summarize_checks(chk: dict[str, torch.Tensor], tol: float) -> dict:
    return {k: {"events_violated": int((x > tol).sum()), "max": float(x.max())} for k, x in chk.items()}


def compare_solvers(es, rules: Rules, main: dict, main_solver: str, k: int, env_cfg, log=say) -> dict:
    """Solve the first ``k`` events with the other solver too; both plans replayed through the env."""
    sub = es.subset(range(k))
    T = sub.td["v"].shape[1]
    other = "torch" if main_solver == "ipopt" else "ipopt"
    o = solve(sub, rules, other, 1, None, log=None)
    plans = {main_solver: main["accel"][:k, :T], other: o["accel"]}
    fuel, hard, relaxed = {}, {}, {}
    for name, plan in plans.items():
        tr = tj.replay(sub, plan, env_cfg)
        chk = check_trajectories(tr, plan, sub, rules)
        fuel[name] = event_fuel_ml(tr, rules)
        hard[name] = float(torch.stack([chk[h] for h in HARD]).max())
        relaxed[name] = float(chk["gap_rule_m"].max())
    d = 100.0 * (fuel["torch"] / fuel["ipopt"] - 1.0)
    res = {
        "events": k,
        "other_solver": other,
        "other_solve_s": round(o["solve_s"], 3),
        "fuel_torch_vs_ipopt_pct_mean": float(d.mean()),
        "fuel_torch_vs_ipopt_pct_max": float(d.max()),
        "fuel_torch_vs_ipopt_pct_min": float(d.min()),
        "fuel_total_torch_vs_ipopt_pct": float(100.0 * (fuel["torch"].sum() / fuel["ipopt"].sum() - 1.0)),
        "ipopt_max_hard_violation": hard["ipopt"],
        "torch_max_hard_violation": hard["torch"],
        "ipopt_relaxed_max_m": relaxed["ipopt"],
        "torch_relaxed_max_m": relaxed["torch"],
        "per_event_fuel_torch_vs_ipopt_pct": [round(float(x), 3) for x in d],
    }
    log(
        f"[oracle] solver check on {k} events: torch fuel vs IPOPT {res['fuel_torch_vs_ipopt_pct_mean']:+.2f} % "
        f"mean (min {res['fuel_torch_vs_ipopt_pct_min']:+.2f}, max {res['fuel_torch_vs_ipopt_pct_max']:+.2f}), "
        f"total {res['fuel_total_torch_vs_ipopt_pct']:+.2f} %; hard violations ipopt "
        f"{res['ipopt_max_hard_violation']:.1e}, torch {res['torch_max_hard_violation']:.1e}"
    )
    return res
