"""The oracle for all events at once: an augmented Lagrangian with L-BFGS over the differentiable
torch simulator (the same ``step_kinematics`` gap update and a smooth VT-Micro, see ``problem``).

Decision variable: the padded plan a [N, T-1], minimised by L-BFGS (strong Wolfe line search) in
each augmented-Lagrangian round, coarse to fine: first linear between knots ``torch_coarse``
steps apart, then every step.  v and gap follow from a by cumulative sums of the env's update
(no speed floor: it is a constraint, as in the NLP).  Hard constraints (action bounds, speed
floor, jerk, collision, end position) get multipliers and a quadratic penalty; the gap rule keeps
the NLP's exact L1 penalty (its slack).  Single shooting with a quasi-Newton method: it finds feasible
plans but stops short of IPOPT's optimum (see the solver check in metrics.json).
"""

from __future__ import annotations

import time

import torch

from ...physics.fuel_models import fuel_model, reward_scale_factor
from ...physics.metrics import valid_mask
from ...physics.vehicle_energy import energy_rate, vehicle_params
from .problem import Rules, end_distance, smooth_fuel_rate


def _simulate(a, v0, gap0, vl, jump, rules: Rules):
    dt = rules.dt
    v = torch.cat([v0[:, None], v0[:, None] + dt * torch.cumsum(a, 1)], 1)
    rel = vl - v
    dg = rules.gap_step(v[:, :-1], rel[:, :-1], a, vl[:, 1:]) + jump[:, 1:]
    gap = torch.cat([gap0[:, None], gap0[:, None] + torch.cumsum(dg, 1)], 1)
    return v, gap


def _expand(z: torch.Tensor, K: int, T: int) -> torch.Tensor:
    """A plan of ``K`` knots [N, K] (linear between them) at every one of the T - 1 steps [N, T - 1]."""
    if K == T - 1:
        return z
    return torch.nn.functional.interpolate(z[:, None], size=T - 1, mode="linear", align_corners=True)[:, 0]


def _objective(name: str, dt: float, rules: Rules, p):
    """The minimised rate of (v_t, a_t), in VT-Micro's mL/s: VT-Micro made smooth, or a vehicle's power
    model (``power:<vehicle>``) divided by its humans' ratio to VT-Micro (``reward_scale_factor``), so
    that the penalties keep their scale."""
    if name == "vt_micro":
        return lambda v, a: smooth_fuel_rate(v, a, rules.fuel_a_min, p.fuel_blend)
    m, scale = fuel_model(name), reward_scale_factor(name)
    params = vehicle_params(m.vehicle)
    return lambda v, a: energy_rate(v, a, dt, params) / scale


def solve_batch(es, rules: Rules, a_init: torch.Tensor | None = None, log=None) -> dict:
    """Solve every event of ``es``; returns ``accel`` [N, T] (0 past each event's last step), the
    per-event largest hard-constraint violation of the solver's own model, the relaxation and time."""
    p, dt = rules.p, rules.dt
    t0 = time.perf_counter()
    td = es.td
    f = dict(dtype=torch.float64)
    vl, jump = td["v_lead"].to(**f), td["lead_jump"].to(**f)
    N, T = vl.shape
    L = es.length
    step_m = valid_mask(L - 1, T - 1).to(**f)  # a_t, t = 0..L-2
    state_m = step_m  # states 1..L-1 (aligned with v[:, 1:])
    jerk_m = step_m[:, 1:]  # a_t - a_{t-1}, t = 1..L-2
    v0, gap0 = td["v"][:, 0].to(**f), td["gap"][:, 0].to(**f)
    d_req = end_distance(es, rules)
    if a_init is None:  # constant speed: on 20 test events it ends nearer IPOPT than the human's or IDM's plan
        a_init = torch.zeros(N, T - 1)
    a0 = a_init.to(**f).clamp(rules.a_min, rules.a_max) * step_m
    lam = None
    rho = p.torch_rho
    J = p.jerk_max * dt

    rate = _objective(p.objective, dt, rules, p)

    def terms(a):
        v, gap = _simulate(a, v0, gap0, vl, jump, rules)
        fuel = (rate(v[:, :-1], a) * step_m).sum(1) * dt
        relax = (rules.required_gap(v[:, 1:], vl[:, 1:]) - gap[:, 1:]).clamp_min(0) * state_m
        da = a[:, 1:] - a[:, :-1]
        dist = (0.5 * dt * (v[:, :-1] + v[:, 1:]) * step_m).sum(1)
        cons = torch.cat(
            [
                (rules.a_min - a) * step_m,
                (a - rules.a_max) * step_m,
                (rules.v_min - v[:, 1:]) * state_m,
                (da - J) * jerk_m,
                (-da - J) * jerk_m,
                -gap[:, 1:] * state_m,
                (d_req - dist)[:, None],
            ],
            1,
        )
        return fuel, relax, cons

    # coarse to fine: first the plan linear between knots every ``torch_coarse`` steps (few, well
    # conditioned variables), then every step from there; the multipliers carry over
    K = max(2, -(-(T - 1) // p.torch_coarse) + 1)
    stages = [("coarse", K)] if p.torch_coarse > 1 else []
    stages.append(("fine", T - 1))
    z, K_prev = None, None
    for stage, K in stages:
        if z is None:  # knots: the initial plan sampled at the knot times
            pos = torch.linspace(0, T - 2, K).round().long() if K < T - 1 else torch.arange(T - 1)
            z = a0[:, pos].clone().requires_grad_(True)
        else:  # the previous stage's plan, every step
            z = _expand(z, K_prev, T).detach().requires_grad_(True)
        K_prev = K

        for k in range(p.torch_outer):
            opt = torch.optim.LBFGS(
                [z],
                lr=1.0,
                max_iter=p.torch_inner,
                history_size=20,
                tolerance_grad=1e-9,
                tolerance_change=1e-12,
                line_search_fn="strong_wolfe",
            )

            def closure(opt=opt, z=z, K=K, rho=rho):
                nonlocal lam
                opt.zero_grad()
                fuel, relax, cons = terms(_expand(z, K, T) * step_m)
                if lam is None:
                    lam = torch.zeros_like(cons).detach()
                pen = 0.5 * rho * (cons + lam / rho).clamp_min(0).pow(2) - 0.5 * lam.pow(2) / rho
                loss = fuel.sum() + p.slack_penalty * relax.sum() + pen.sum()
                loss.backward()
                return loss

            opt.step(closure)
            with torch.no_grad():
                fuel, relax, cons = terms(_expand(z, K, T) * step_m)
                lam = (lam + rho * cons).clamp_min(0)
                viol = cons.clamp_min(0).amax(1)
                rho = min(rho * 2.0, 1e4)
            if log:
                log(
                    f"  torch solver {stage} round {k + 1}/{p.torch_outer}: fuel {float(fuel.sum()) / 1000:.3f} L, "
                    f"max violation {float(viol.max()):.2e}, relaxed events {int((relax.amax(1) > 1e-6).sum())}, "
                    f"{time.perf_counter() - t0:.1f} s"
                )
    out = torch.zeros(N, T, **f)
    out[:, : T - 1] = (_expand(z, K, T).detach() * step_m).clamp(rules.a_min, rules.a_max)
    return {
        "accel": out,
        "max_violation": viol,
        "relaxed_max_m": relax.amax(1),
        "objective_fuel_ml": fuel,
        "solve_s": time.perf_counter() - t0,
    }
