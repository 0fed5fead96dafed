"""The oracle's NLP per event, solved with IPOPT through CasADi; events in parallel with joblib.

Multiple shooting: a, s (gap-rule slack), v and gap are all variables, tied by the env's update
as equality constraints, so the Jacobian stays sparse (see ``problem`` for the constraints).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from ...params import PlatoonParams
from ...physics.platoon import equilibrium_gap, simulate_behind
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


def _car(opti, pb: EventProblem, rules: Rules):
    """The controlled car's part of the NLP: its variables (a, gap-rule slack s, v, gap), the env's
    update and every rule of ``problem``; returns them and its smooth fuel (mL)."""
    import casadi as ca  # optional: the oracle extra (casadi)

    p, dt, N = rules.p, rules.dt, pb.L - 1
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
    opti.subject_to(ca.sum1(0.5 * dt * (v[:-1] + v[1:])) >= pb.end_dist)
    fuel_ml = ca.sum1(smooth_fuel_rate(v[:-1], a, rules.fuel_a_min, p.fuel_blend, CasadiOps)) * dt
    return a, s, v, g, fuel_ml


def _drivers(opti, pb: EventProblem, rules: Rules, v):
    """The string's part of the NLP: the ``rules.behind.k`` drivers behind the car's speeds ``v``.

    Their speeds and gaps are variables tied by their IDM step (the env's update, as
    ``physics.platoon.drivers_step``) as equality constraints, so the Jacobian stays sparse. Smooth for
    the solver: IDM's max(0, .) in the desired gap and in its free-road term's speed are smooth
    functions of the oracle's ``fuel_blend`` width (in m and m/s); the drivers' clamp at -b_max and at
    speed 0 are left out (they act only in emergencies; the reported fuel is the exact replay's, with
    both, and so is every check). No driver collides (gap >= 0; IDM reads the gap floored at
    ``gap_eps``, smooth here), and each ends no further back than it does behind the recorded human,
    with an exact L1 slack ``lag`` (``slack_penalty`` mL per m, as the gap rule's). Returns the
    variables V, G [k, L], ``lag`` [k], the drivers' smooth fuel (mL) and their baseline distances [k]."""
    import casadi as ca  # optional: the oracle extra (casadi)

    p, dt, b = rules.p, rules.dt, rules.behind
    N, K, d, w = pb.L - 1, b.k, b.driver, p.fuel_blend
    V, G, lag = opti.variable(K, N + 1), opti.variable(K, N + 1), opti.variable(K)
    base_v, _ = _behind_guess(pb, pb.human_v, rules)  # the drivers behind the recorded human
    base_dist = (0.5 * dt * (base_v[:, :-1] + base_v[:, 1:])).sum(1)
    opti.subject_to(lag >= 0)
    fuel_ml = 0
    for j in range(K):
        ahead = v.T if j == 0 else V[j - 1, :]  # [1, N + 1]
        vj, gj = V[j, :], G[j, :]
        r = ahead - vj
        s_star = d.s0 + w * CasadiOps.softplus((vj * d.T - vj * r / (2.0 * (d.a * d.b) ** 0.5)) / w)
        v_pos = 0.5 * (vj + ca.sqrt(vj**2 + w**2))  # max(v, 0) and max(gap, gap_eps), smooth and > 0:
        g_pos = b.gap_eps + 0.5 * (gj - b.gap_eps + ca.sqrt((gj - b.gap_eps) ** 2 + w**2))  # (powers, 1/gap)
        aj = d.a * (1.0 - (v_pos / d.v0) ** d.delta - (s_star / g_pos) ** 2)[:, :-1]
        opti.subject_to(vj[0] == pb.v0)
        opti.subject_to(gj[0] == float(equilibrium_gap(torch.tensor(pb.v0, dtype=torch.float64), d)))
        opti.subject_to(vj[1:] == vj[:-1] + aj * dt)
        opti.subject_to(gj[1:] == gj[:-1] + rules.gap_step(vj[:-1], r[:-1], aj, ahead[1:]))
        opti.subject_to(gj[1:] >= 0)
        opti.subject_to(ca.sum2(0.5 * dt * (vj[:-1] + vj[1:])) + lag[j] >= float(base_dist[j]) - p.end_margin_m)
        fuel_ml = fuel_ml + ca.sum2(smooth_fuel_rate(vj[:-1], aj, rules.fuel_a_min, w, CasadiOps)) * dt
    return V, G, lag, fuel_ml, base_dist


def solve_event(pb: EventProblem, rules: Rules, a0: np.ndarray | None = None) -> dict:
    """Solve one event; returns the plan ``accel`` [L-1] and IPOPT's report. With ``rules.behind`` (the
    string's oracle) the drivers behind the car join the NLP (``_drivers``) and their fuel the objective;
    ``a0``: the starting plan (default: ``initial_guess``; the string's: the car-alone optimum)."""
    import casadi as ca  # optional: the oracle extra (casadi)

    p, dt = rules.p, rules.dt
    t0 = time.perf_counter()
    opti = ca.Opti()
    a, s, v, g, fuel_ml = _car(opti, pb, rules)
    behind_ml, slack_m = 0, ca.sum1(s)
    if rules.behind is not None:
        V, G, lag, behind_ml, base_dist = _drivers(opti, pb, rules, v)
        slack_m = slack_m + ca.sum1(lag)
    opti.minimize(fuel_ml + behind_ml + p.slack_penalty * slack_m)
    a0 = initial_guess(pb, rules) if a0 is None else a0
    v0, g0 = rollout(pb, a0, rules)
    opti.set_initial(a, a0)
    opti.set_initial(v, v0)
    opti.set_initial(g, g0)
    opti.set_initial(s, np.maximum(rules.required_gap(v0[1:], pb.v_lead[1:]) - g0[1:], 0.0))
    if rules.behind is not None:
        V0, G0 = _behind_guess(pb, v0, rules)
        opti.set_initial(V, V0)
        opti.set_initial(G, G0)
        opti.set_initial(lag, np.maximum(base_dist - (0.5 * dt * (V0[:, :-1] + V0[:, 1:])).sum(1), 0.0))
    opti.solver(
        "ipopt",
        {"print_time": False},
        {"print_level": 0, "sb": "yes", "max_iter": int(p.max_iter), "tol": float(p.tol)},
    )
    try:
        opti.solve_limited()
    except RuntimeError:  # IPOPT gave up (e.g. infeasible): reported per event, never hidden
        pass
    st = opti.stats()
    val = opti.debug.value
    acc = np.asarray(val(a), dtype=np.float64).reshape(-1)
    slack = np.asarray(val(s), dtype=np.float64).reshape(-1)
    vv = np.asarray(val(v), dtype=np.float64).reshape(-1)
    out = {
        "index": pb.index,
        "name": pb.name,
        "accel": acc,
        "converged": bool(st.get("success", False)),
        "status": str(st.get("return_status", "?")),
        "iterations": int(st.get("iter_count", -1)),
        "objective_fuel_ml": float(val(fuel_ml + behind_ml)),
        "exact_fuel_ml": exact_fuel_ml(vv, acc, rules),
        "relaxed_max_m": float(slack.max()),
        "relaxed_steps": int((slack > 1e-6).sum()),
        "solve_s": time.perf_counter() - t0,
    }
    if rules.behind is not None:
        out["objective_behind_fuel_ml"] = float(val(behind_ml))
        out["behind_lag_max_m"] = float(np.asarray(val(lag)).max())  # the drivers' end-position rule's relaxation
    return out


def _behind_guess(pb: EventProblem, v_first: np.ndarray, rules: Rules) -> tuple[np.ndarray, np.ndarray]:
    """The drivers' speeds and gaps [k, L] behind a first car with speeds ``v_first`` [L], exactly as
    ``physics.platoon.simulate_behind`` drives them (the string NLP's starting point)."""
    b = rules.behind
    out = simulate_behind(
        torch.as_tensor(v_first, dtype=torch.float64)[None],
        torch.tensor([pb.L]),
        b.k,
        PlatoonParams(b_max=b.b_max),
        b.driver,
        rules.dt,
        rules.gap_update,
    )
    return out["v"][0].numpy(), out["gap"][0].numpy()


def _worker(pb: EventProblem, rules: Rules) -> dict:
    torch.set_num_threads(1)
    if rules.behind is None:
        return solve_event(pb, rules)
    alone = solve_event(pb, rules.alone())  # the string's NLP starts from the car-alone optimum
    r = solve_event(pb, rules, alone["accel"])
    r["solve_s"] += alone["solve_s"]
    r["alone_converged"], r["alone_accel"] = alone["converged"], alone["accel"]
    return r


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
