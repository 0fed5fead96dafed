"""The oracle's NLP per event, solved with IPOPT through CasADi; events in parallel with joblib.

Multiple shooting: a, s (gap-rule slack), v and gap are all variables, tied by the env's update
as equality constraints, so the Jacobian stays sparse (see ``problem`` for the constraints).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from .problem import CasadiOps, EventProblem, Rules, exact_fuel_ml, smooth_fuel_rate


def initial_guess(pb: EventProblem, rules: Rules) -> np.ndarray:
    """The human's accelerations held to the bounds, the jerk bound and the speed floor."""
    a = np.clip(pb.human_accel, rules.a_min, rules.a_max)
    v, out = pb.v0, np.empty_like(a)
    dj = rules.p.jerk_max * rules.dt
    for t, x in enumerate(a):
        if t:
            x = min(max(x, out[t - 1] - dj), out[t - 1] + dj)
        x = max(x, (rules.v_min - v) / rules.dt)
        out[t] = x
        v = v + x * rules.dt
    return out


def rollout(pb: EventProblem, a: np.ndarray, rules: Rules) -> tuple[np.ndarray, np.ndarray]:
    """v [L], gap [L] of a plan under the NLP's update (the env's, without its floor)."""
    v = pb.v0 + rules.dt * np.concatenate([[0.0], np.cumsum(a)])
    rel = pb.v_lead - v
    dg = rules.gap_step(v[:-1], rel[:-1], a, pb.v_lead[1:]) + pb.jump[1:]
    return v, pb.gap0 + np.concatenate([[0.0], np.cumsum(dg)])


def solve_event(pb: EventProblem, rules: Rules, a0: np.ndarray | None = None) -> dict:
    """Solve one event; returns the plan ``accel`` [L-1] and IPOPT's report."""
    import casadi as ca  # optional: the oracle extra (casadi)

    p, dt = rules.p, rules.dt
    t0 = time.perf_counter()
    N = pb.L - 1
    opti = ca.Opti()
    a, s = opti.variable(N), opti.variable(N)
    v, g = opti.variable(N + 1), opti.variable(N + 1)
    vl, jump = ca.DM(pb.v_lead), ca.DM(pb.jump)
    rel = vl - v
    opti.subject_to(v[0] == pb.v0)
    opti.subject_to(g[0] == pb.gap0)
    opti.subject_to(v[1:] == v[:-1] + a * dt)
    opti.subject_to(g[1:] == g[:-1] + rules.gap_step(v[:-1], rel[:-1], a, vl[1:]) + jump[1:])
    opti.subject_to(opti.bounded(rules.a_min, a, rules.a_max))
    opti.subject_to(v[1:] >= rules.v_min)
    if N > 1:
        opti.subject_to(opti.bounded(-p.jerk_max * dt, a[1:] - a[:-1], p.jerk_max * dt))
    opti.subject_to(g[1:] >= 0)
    opti.subject_to(s >= 0)
    opti.subject_to(g[1:] + s >= rules.required_gap(v[1:], vl[1:]))
    opti.subject_to(ca.sum1(0.5 * dt * (v[:-1] + v[1:])) >= pb.human_dist - p.end_margin_m)
    fuel_ml = ca.sum1(smooth_fuel_rate(v[:-1], a, rules.fuel_a_min, p.fuel_blend, CasadiOps)) * dt
    opti.minimize(fuel_ml + p.slack_penalty * ca.sum1(s))
    a0 = initial_guess(pb, rules) if a0 is None else a0
    v0, g0 = rollout(pb, a0, rules)
    opti.set_initial(a, a0)
    opti.set_initial(v, v0)
    opti.set_initial(g, g0)
    opti.set_initial(s, np.maximum(rules.required_gap(v0[1:], pb.v_lead[1:]) - g0[1:], 0.0))
    opti.solver("ipopt", {"print_time": False},
                {"print_level": 0, "sb": "yes", "max_iter": int(p.max_iter), "tol": float(p.tol)})
    try:
        opti.solve_limited()
    except RuntimeError:  # IPOPT gave up (e.g. infeasible): reported per event, never hidden
        pass
    st = opti.stats()
    val = opti.debug.value
    acc = np.asarray(val(a), dtype=np.float64).reshape(-1)
    slack = np.asarray(val(s), dtype=np.float64).reshape(-1)
    vv = np.asarray(val(v), dtype=np.float64).reshape(-1)
    return {
        "index": pb.index, "name": pb.name, "accel": acc,
        "converged": bool(st.get("success", False)), "status": str(st.get("return_status", "?")),
        "iterations": int(st.get("iter_count", -1)),
        "objective_fuel_ml": float(val(fuel_ml)), "exact_fuel_ml": exact_fuel_ml(vv, acc, rules),
        "relaxed_max_m": float(slack.max()), "relaxed_steps": int((slack > 1e-6).sum()),
        "solve_s": time.perf_counter() - t0,
    }


def _worker(pb: EventProblem, rules: Rules) -> dict:
    torch.set_num_threads(1)
    return solve_event(pb, rules)


def solve_events(problems: list[EventProblem], rules: Rules, n_jobs: int = 1, on_result=None):
    """Solve every event (joblib processes when n_jobs > 1); ``on_result(result)`` is called as each
    finishes (progress, per-event files). Returns the results in event order."""
    out = []
    if n_jobs == 1:
        gen = (_worker(pb, rules) for pb in problems)
    else:
        from joblib import Parallel, delayed  # optional: the oracle extra (joblib)

        gen = Parallel(n_jobs=n_jobs, return_as="generator_unordered")(delayed(_worker)(pb, rules) for pb in problems)
    for r in gen:
        out.append(r)
        if on_result is not None:
            on_result(r)
    return sorted(out, key=lambda r: r["index"])
