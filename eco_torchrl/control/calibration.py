"""IDM calibrated on recorded events: the objective of a population of IDM parameter sets over every
event at once, and its two optimisers (CMA-ES, Adam through the differentiable simulation). The
command is ``python -m eco_torchrl.calibrate`` (``apps/calibrate.py``, where the method and its
output are described).

Every candidate drives every event through ``physics.idm.simulate``, the update the env uses
(``step_kinematics`` with the config's ``env.dt``, ``env.a_min``/``env.a_max``, ``env.v_min`` and
``env.gap_update``), from the recorded initial state against the recorded lead speeds. A whole
population of P candidates x N events is one [P, N] tensor batch (a loop over time only).

Objective (lower is better), averaged over the N training events i:

    J = mean_i [ RMSE(gap_i) / RMS(gap_obs_i) + w_speed * RMSE(v_i) / RMS(v_obs_i) ]
        + collision_penalty * (share of events whose simulated gap went below 0)

RMSE and RMS run over each event's recorded states. The gap term is the spacing-based
normalised RMSE that Punzo et al. recommend for car-following calibration; the speed term
keeps the speed profile honest; both are dimensionless. ``collision_penalty`` (default 10)
makes any collided event cost far more than the fit gains.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np
import torch

from ..params import PARAM_NAMES, ConfigError, Count, EcoError, NonNegative, Positive, Text, choice
from ..physics.idm import idm_acceleration, simulate


class CalibrationError(EcoError, ValueError):
    """A bad calibration config; the message starts with the key."""


# ------------------------------------------------------------------ the calibrate group (conf/calibrate.yaml)
DEFAULT_BOUNDS = {  # search box, per parameter [lo, hi]
    "v0": [10.0, 45.0],
    "T": [0.3, 3.0],
    "a": [0.1, 4.0],
    "b": [0.1, 5.0],
    "delta": [1.0, 8.0],
    "s0": [0.1, 6.0],
}


@dataclass
class CalibrateOptions:
    method: choice("cmaes", "gradient") = "cmaes"  # CMA-ES over the box, or Adam through the simulation
    generations: Count = 60  # cmaes
    population: Count = 16  # cmaes candidates per generation (one batch)
    sigma: Positive = 0.2  # cmaes initial step, as a share of each bound's width
    iterations: Count = 60  # gradient: Adam steps
    lr: Positive = 0.1  # gradient: Adam learning rate on the unconstrained parameters
    w_speed: NonNegative = 1.0  # weight of the speed NRMSE beside the gap's
    collision_penalty: NonNegative = 10.0  # objective added per collision
    # the search box, [lo, hi] per IDM parameter
    bounds: Dict[str, List[float]] = field(default_factory=lambda: {k: list(v) for k, v in DEFAULT_BOUNDS.items()})
    out: Optional[Text] = None  # default conf/idm/calibrated_<data.source>.yaml
    threads: Count = 1  # torch threads

    def rules(self, at: str) -> None:
        """A search box or a population the fit cannot use."""
        b = dict(self.bounds)
        if set(b) != set(PARAM_NAMES):
            raise ConfigError(f"{at}bounds", f"needs exactly the keys {', '.join(PARAM_NAMES)}, got {', '.join(b)}")
        for k in PARAM_NAMES:
            floor = 0.0 if k == "s0" else 1e-6
            if len(b[k]) != 2 or not floor <= b[k][0] < b[k][1]:
                raise ConfigError(f"{at}bounds.{k}", f"must be [lo, hi] with {floor} <= lo < hi, got {list(b[k])}")
        if self.method == "cmaes" and self.population < 4:
            raise ConfigError(f"{at}population", f"CMA-ES needs >= 4 candidates, got {self.population}")


# ------------------------------------------------------------------ objective
def _soft_clamp(a: torch.Tensor, lo: float, hi: float, k: float = 10.0) -> torch.Tensor:
    """A smooth clamp to [lo, hi] (softplus corners of width ~1/k); equals ``a`` well inside."""
    f = torch.nn.functional.softplus
    return hi - f(hi - (lo + f(a - lo, beta=k)), beta=k)


def event_errors(params: torch.Tensor, es, env_cfg, smooth: bool = False) -> dict[str, torch.Tensor]:
    """Per-candidate, per-event errors of IDM ``params`` [P, 6] on the events ``es``: ``gap_nrmse``,
    ``v_nrmse``, ``gap_rmse`` (m), ``v_rmse`` (m/s), ``collided``, each [P, N]."""
    td = es.td
    dtype = params.dtype
    gap_obs, v_obs, v_lead = td["gap"].to(dtype), td["v"].to(dtype), td["v_lead"].to(dtype)
    N, T = v_obs.shape
    P = params.shape[0]
    p = params[:, None, :]  # [P, 1, 6] against states [P, N]
    if smooth:
        lo, hi = float(env_cfg.a_min), float(env_cfg.a_max)
        fn, a_lo, a_hi = (lambda v, g, r: _soft_clamp(idm_acceleration(v, g, r, p), lo, hi)), -math.inf, math.inf
    else:
        fn, a_lo, a_hi = (lambda v, g, r: idm_acceleration(v, g, r, p)), float(env_cfg.a_min), float(env_cfg.a_max)
    out = simulate(
        gap_obs[:, 0].expand(P, N),
        v_obs[:, 0].expand(P, N),
        v_lead,
        es.length,
        fn,
        dt=float(env_cfg.dt),
        v_min=float(env_cfg.v_min),
        a_min=a_lo,
        a_max=a_hi,
        gap_update=str(env_cfg.gap_update),
    )
    mask = es.valid_mask(T).to(dtype)
    L = mask.sum(-1)

    def rms(x):
        return torch.sqrt((x.square() * mask).sum(-1) / L)

    gap_rmse, v_rmse = rms(out["gap"] - gap_obs), rms(out["v"] - v_obs)
    return {
        "gap_rmse": gap_rmse,
        "v_rmse": v_rmse,
        "gap_nrmse": gap_rmse / rms(gap_obs),
        "v_nrmse": v_rmse / rms(v_obs),
        "collided": out["collided"],
    }


def objective(err: dict[str, torch.Tensor], w_speed: float, collision_penalty: float) -> torch.Tensor:
    """J per candidate [P] (see the module docstring)."""
    fit = (err["gap_nrmse"] + w_speed * err["v_nrmse"]).mean(-1)
    return fit + collision_penalty * err["collided"].to(fit.dtype).mean(-1)


def summary(params: torch.Tensor, es, env_cfg, opts) -> dict:
    """Errors of one parameter set [6] on ``es`` (hard clamp, as the env)."""
    with torch.no_grad():
        e = event_errors(params[None], es, env_cfg)
        J = objective(e, opts.w_speed, opts.collision_penalty)
    return {
        "objective": float(J[0]),
        "gap_nrmse": float(e["gap_nrmse"].mean()),
        "v_nrmse": float(e["v_nrmse"].mean()),
        "gap_rmse_m": float(e["gap_rmse"].mean()),
        "v_rmse_ms": float(e["v_rmse"].mean()),
        "collisions": int(e["collided"].sum()),
        "events": len(es),
    }


# ------------------------------------------------------------------ methods
def _bounds(opts) -> tuple[torch.Tensor, torch.Tensor]:
    """The search box as (lo, hi) [6] tensors (its checks: ``params.CalibrateOptions.rules``)."""
    b = dict(opts.bounds)
    lo = torch.tensor([float(b[k][0]) for k in PARAM_NAMES], dtype=torch.float64)
    hi = torch.tensor([float(b[k][1]) for k in PARAM_NAMES], dtype=torch.float64)
    return lo, hi


def fit_cmaes(es, env_cfg, opts, init: torch.Tensor, seed: int, log=print) -> tuple[torch.Tensor, list]:
    from cmaes import CMA  # optional: the calibrate extra

    lo, hi = _bounds(opts)
    u0 = ((init - lo) / (hi - lo)).clamp(0.0, 1.0).numpy()
    es_ = CMA(
        mean=u0,
        sigma=float(opts.sigma),
        bounds=np.array([[0.0, 1.0]] * len(PARAM_NAMES)),
        seed=int(seed),
        population_size=int(opts.population),
    )
    best, best_J, history = init.clone(), math.inf, []
    for g in range(int(opts.generations)):
        us = [es_.ask() for _ in range(es_.population_size)]
        X = lo + (hi - lo) * torch.tensor(np.stack(us), dtype=torch.float64)
        with torch.no_grad():
            J = objective(event_errors(X, es, env_cfg), opts.w_speed, opts.collision_penalty)
        J = torch.nan_to_num(J, nan=1e6, posinf=1e6)
        es_.tell([(u, float(j)) for u, j in zip(us, J)])
        k = int(J.argmin())
        if float(J[k]) < best_J:
            best_J, best = float(J[k]), X[k].clone()
        history.append({"generation": g + 1, "best": best_J, "mean": float(J.mean())})
        log(
            f"[calibrate] cmaes generation {g + 1}/{opts.generations}: best J {best_J:.5f}, population mean {float(J.mean()):.4f}"
        )
    return best, history


def fit_gradient(es, env_cfg, opts, init: torch.Tensor, log=print) -> tuple[torch.Tensor, list]:
    lo, hi = _bounds(opts)
    u = ((init - lo) / (hi - lo)).clamp(1e-3, 1 - 1e-3)
    z = torch.logit(u).clone().requires_grad_(True)
    opt = torch.optim.Adam([z], lr=float(opts.lr))
    best, best_J, history = init.clone(), math.inf, []
    for it in range(int(opts.iterations)):
        x = lo + (hi - lo) * torch.sigmoid(z)
        J = objective(event_errors(x[None], es, env_cfg, smooth=True), opts.w_speed, opts.collision_penalty)[0]
        Jv = float(J.detach())
        if not math.isfinite(Jv):
            raise CalibrationError(
                f"calibrate.lr: the objective became {Jv} at iteration {it + 1}; lower the learning rate"
            )
        opt.zero_grad()
        J.backward()
        opt.step()
        if Jv < best_J:
            best_J, best = Jv, x.detach().clone()
        history.append({"iteration": it + 1, "objective": Jv})
        if (it + 1) % 10 == 0 or it == 0:
            log(f"[calibrate] gradient iteration {it + 1}/{opts.iterations}: J {Jv:.5f} (best {best_J:.5f})")
    return best, history
