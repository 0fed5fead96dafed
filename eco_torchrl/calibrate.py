"""IDM calibrated on the training events: python -m eco_torchrl.calibrate [data=ngsim] [calibrate.method=cmaes|gradient]

Fits the six IDM parameters (v0, T, a, b, delta, s0) on ``splits.train`` of any data config
and reports the same objective on val and test. Every candidate drives every training event
through ``physics.idm.simulate``, the update the env uses (``step_kinematics`` with the
config's ``env.dt``, ``env.a_min``/``env.a_max``, ``env.v_min`` and ``env.gap_update``), from
the recorded initial state against the recorded lead speeds. A whole population of P
candidates x N events is one [P, N] tensor batch (a loop over time only).

Objective (lower is better), averaged over the N training events i:

    J = mean_i [ RMSE(gap_i) / RMS(gap_obs_i) + w_speed * RMSE(v_i) / RMS(v_obs_i) ]
        + collision_penalty * (share of events whose simulated gap went below 0)

RMSE and RMS run over each event's recorded states. The gap term is the spacing-based
normalised RMSE that Punzo et al. recommend for car-following calibration; the speed term
keeps the speed profile honest; both are dimensionless. ``collision_penalty`` (default 10)
makes any collided event cost far more than the fit gains.

Methods:
- ``calibrate.method=cmaes`` (default): CMA-ES from the ``cmaes`` package over the
  parameters mapped linearly to [0, 1] within ``calibrate.bounds``; seeded by ``seed``; each
  generation's population is evaluated as one batch; progress printed per generation.
- ``calibrate.method=gradient``: Adam through the differentiable simulation. Parameters are
  x = lo + (hi - lo) * sigmoid(z), z unconstrained. Inside the fit the action bounds are a
  smooth clamp (a_min + softplus-blend, ``_soft_clamp``) so the gradient survives at the
  bounds; the collision penalty is piecewise constant (no gradient: the gap term drives the
  fit away from collisions). The reported errors always use the env's hard clamp.

Both start from the config's ``idm`` (the literature parameters, ``conf/idm/ngsim_ga.yaml``).
Output: ``conf/idm/calibrated_<data.source>.yaml`` (or ``calibrate.out=<path>``), selectable
with ``idm=calibrated_<source>`` or as an extra row with ``python evaluate.py
'idm_extra=[calibrated_<source>]'``; and the run dir ``outputs/calibrate/<time>/`` (or
``calibrate.run_dir``) with ``metrics.json`` (parameters, train/val/test errors, time, method).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

import torch

from .config import CONF_DIR, _Common
from .physics.idm import PARAM_NAMES, IDMParams, idm_acceleration, simulate

DEFAULT_BOUNDS = {  # search box, per parameter [lo, hi]
    "v0": [10.0, 45.0], "T": [0.3, 3.0], "a": [0.1, 4.0], "b": [0.1, 5.0], "delta": [1.0, 8.0], "s0": [0.1, 6.0],
}


@dataclass
class CalibrateOptions:
    method: str = "cmaes"  # cmaes | gradient
    generations: int = 60  # cmaes
    population: int = 16  # cmaes candidates per generation (one batch)
    sigma: float = 0.2  # cmaes initial step, as a share of each bound's width
    iterations: int = 60  # gradient: Adam steps
    lr: float = 0.1  # gradient: Adam learning rate on the unconstrained parameters
    w_speed: float = 1.0
    collision_penalty: float = 10.0
    bounds: Dict[str, List[float]] = field(default_factory=lambda: {k: list(v) for k, v in DEFAULT_BOUNDS.items()})
    out: Optional[str] = None  # default conf/idm/calibrated_<data.source>.yaml
    run_dir: Optional[str] = None  # default outputs/calibrate/<time>
    threads: int = 1


@dataclass
class CalibrateConfig(_Common):
    calibrate: CalibrateOptions = field(default_factory=CalibrateOptions)


def _register() -> None:
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="calibrate_schema", node=CalibrateConfig)


_register()


class CalibrationError(ValueError):
    """A bad calibration config; the message starts with the key."""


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
    out = simulate(gap_obs[:, 0].expand(P, N), v_obs[:, 0].expand(P, N), v_lead, es.length, fn, dt=float(env_cfg.dt),
                   v_min=float(env_cfg.v_min), a_min=a_lo, a_max=a_hi, gap_update=str(env_cfg.gap_update))
    mask = es.valid_mask(T).to(dtype)
    L = mask.sum(-1)

    def rms(x):
        return torch.sqrt((x.square() * mask).sum(-1) / L)

    gap_rmse, v_rmse = rms(out["gap"] - gap_obs), rms(out["v"] - v_obs)
    return {"gap_rmse": gap_rmse, "v_rmse": v_rmse, "gap_nrmse": gap_rmse / rms(gap_obs), "v_nrmse": v_rmse / rms(v_obs),
            "collided": out["collided"]}


def objective(err: dict[str, torch.Tensor], w_speed: float, collision_penalty: float) -> torch.Tensor:
    """J per candidate [P] (see the module docstring)."""
    fit = (err["gap_nrmse"] + w_speed * err["v_nrmse"]).mean(-1)
    return fit + collision_penalty * err["collided"].to(fit.dtype).mean(-1)


def summary(params: torch.Tensor, es, env_cfg, opts) -> dict:
    """Errors of one parameter set [6] on ``es`` (hard clamp, as the env)."""
    with torch.no_grad():
        e = event_errors(params[None], es, env_cfg)
        J = objective(e, opts.w_speed, opts.collision_penalty)
    return {"objective": float(J[0]), "gap_nrmse": float(e["gap_nrmse"].mean()), "v_nrmse": float(e["v_nrmse"].mean()),
            "gap_rmse_m": float(e["gap_rmse"].mean()), "v_rmse_ms": float(e["v_rmse"].mean()),
            "collisions": int(e["collided"].sum()), "events": len(es)}


# ------------------------------------------------------------------ methods
def _bounds(opts) -> tuple[torch.Tensor, torch.Tensor]:
    b = dict(opts.bounds)
    if set(b) != set(PARAM_NAMES):
        raise CalibrationError(f"calibrate.bounds: needs exactly the keys {', '.join(PARAM_NAMES)}, got {', '.join(b)}")
    for k in PARAM_NAMES:
        if len(b[k]) != 2 or not b[k][0] < b[k][1]:
            raise CalibrationError(f"calibrate.bounds.{k}: must be [lo, hi] with lo < hi, got {list(b[k])}")
        floor = 0.0 if k == "s0" else 1e-6
        if b[k][0] < floor:
            raise CalibrationError(f"calibrate.bounds.{k}: lower bound {b[k][0]} must be >= {floor}")
    lo = torch.tensor([float(b[k][0]) for k in PARAM_NAMES], dtype=torch.float64)
    hi = torch.tensor([float(b[k][1]) for k in PARAM_NAMES], dtype=torch.float64)
    return lo, hi


def fit_cmaes(es, env_cfg, opts, init: torch.Tensor, seed: int, log=print) -> tuple[torch.Tensor, list]:
    from cmaes import CMA
    import numpy as np

    lo, hi = _bounds(opts)
    u0 = ((init - lo) / (hi - lo)).clamp(0.0, 1.0).numpy()
    es_ = CMA(mean=u0, sigma=float(opts.sigma), bounds=np.array([[0.0, 1.0]] * len(PARAM_NAMES)), seed=int(seed),
              population_size=int(opts.population))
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
        log(f"[calibrate] cmaes generation {g + 1}/{opts.generations}: best J {best_J:.5f}, population mean {float(J.mean()):.4f}")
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
            raise CalibrationError(f"calibrate.lr: the objective became {Jv} at iteration {it + 1}; lower the learning rate")
        opt.zero_grad()
        J.backward()
        opt.step()
        if Jv < best_J:
            best_J, best = Jv, x.detach().clone()
        history.append({"iteration": it + 1, "objective": Jv})
        if (it + 1) % 10 == 0 or it == 0:
            log(f"[calibrate] gradient iteration {it + 1}/{opts.iterations}: J {Jv:.5f} (best {best_J:.5f})")
    return best, history


# ------------------------------------------------------------------ config files
def load_idm(name: str) -> IDMParams:
    """An IDM config by ``conf/idm/<name>.yaml`` name or by path to a .yaml file."""
    from omegaconf import OmegaConf

    p = Path(name)
    if not (p.suffix in (".yaml", ".yml") and p.is_file()):
        p = Path(CONF_DIR) / "idm" / f"{name}.yaml"
    if not p.is_file():
        have = sorted(q.stem for q in (Path(CONF_DIR) / "idm").glob("*.yaml"))
        raise ValueError(f"no IDM config '{name}' (a .yaml path or one of: {', '.join(have)})")
    try:
        return IDMParams(**OmegaConf.to_container(OmegaConf.load(p)))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{p}: {e}") from None


def write_idm_yaml(path: Path, params: IDMParams, header: list[str]) -> Path:
    units = {"v0": "m/s", "T": "s", "a": "m/s^2", "b": "m/s^2", "delta": "", "s0": "m"}
    lines = [f"# {h}" for h in header]
    for k in PARAM_NAMES:
        lines.append(f"{k}: {getattr(params, k):.6g}" + (f"   # {units[k]}" if units[k] else ""))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path


# ------------------------------------------------------------------ the tool
def run(cfg, argv: list[str] | None = None, log=print) -> dict:
    from .data import build_splits

    opts = cfg.calibrate
    if opts.method not in ("cmaes", "gradient"):
        raise CalibrationError(f"calibrate.method: unknown '{opts.method}' (choose cmaes or gradient)")
    for k in ("generations", "population", "iterations", "threads"):
        if int(getattr(opts, k)) < 1:
            raise CalibrationError(f"calibrate.{k}: must be >= 1, got {getattr(opts, k)}")
    if not opts.population >= 4 and opts.method == "cmaes":
        raise CalibrationError(f"calibrate.population: CMA-ES needs >= 4 candidates, got {opts.population}")
    _bounds(opts)
    torch.set_num_threads(int(opts.threads))
    torch.manual_seed(int(cfg.seed))
    splits = build_splits(cfg.data)
    log(f"[calibrate] {splits.describe()}; fitting IDM on train ({len(splits.train)} events, {splits.train.n_steps} steps)"
        f" with {opts.method}")
    init = IDMParams(**cfg.idm).tensor(dtype=torch.float64)
    t0 = time.perf_counter()
    if opts.method == "cmaes":
        best, history = fit_cmaes(splits.train, cfg.env, opts, init, cfg.seed, log)
    else:
        best, history = fit_gradient(splits.train, cfg.env, opts, init, log)
    fit_s = time.perf_counter() - t0
    params = IDMParams.from_tensor(best)
    errors = {name: summary(best, splits.get(name), cfg.env, opts) for name in ("train", "val", "test")}
    literature = {name: summary(init, splits.get(name), cfg.env, opts) for name in ("train", "val", "test")}
    source = str(cfg.data.source)
    out = Path(opts.out) if opts.out else Path(CONF_DIR) / "idm" / f"calibrated_{source}.yaml"
    cmd = "python -m eco_torchrl.calibrate " + " ".join(argv or [])
    write_idm_yaml(out, params, [
        f"IDM calibrated here on the training events: {cmd.strip()}",
        f"data: {splits.data}, split {splits.split}, train {len(splits.train)} events; method {opts.method};"
        f" objective J train {errors['train']['objective']:.5f}, val {errors['val']['objective']:.5f}"
        f" (J = mean gap NRMSE + {opts.w_speed:g} x speed NRMSE + {opts.collision_penalty:g} x collided share;"
        " eco_torchrl/calibrate.py)",
    ])
    rd = Path(opts.run_dir) if opts.run_dir else Path("outputs/calibrate") / time.strftime("%Y-%m-%d_%H-%M-%S")
    rd.mkdir(parents=True, exist_ok=True)
    result = {"data": splits.data, "split": splits.split, "method": opts.method, "command": cmd.strip(),
              "params": {k: getattr(params, k) for k in PARAM_NAMES}, "init_params": dict(cfg.idm),
              "errors": errors, "literature_errors": literature, "fit_seconds": fit_s,
              "objective": {"w_speed": opts.w_speed, "collision_penalty": opts.collision_penalty},
              "config_file": str(out), "history": history}
    (rd / "metrics.json").write_text(json.dumps(result, indent=2))
    log("[calibrate] parameters: " + ", ".join(f"{k}={getattr(params, k):.4g}" for k in PARAM_NAMES))
    for name in ("train", "val", "test"):
        e, l_ = errors[name], literature[name]
        log(f"[calibrate] {name:5s} J {e['objective']:.5f} (literature {l_['objective']:.5f}); gap RMSE {e['gap_rmse_m']:.3f} m,"
            f" speed RMSE {e['v_rmse_ms']:.3f} m/s, collisions {e['collisions']}/{e['events']}")
    log(f"[calibrate] fit took {fit_s:.1f} s; wrote {out} (select with idm={out.stem} or idm_extra=[{out.stem}])"
        f" and {rd / 'metrics.json'}")
    return result


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    from .config import compose
    from .data import DataError

    try:
        cfg = compose("calibrate", argv)
    except Exception as e:  # Hydra / OmegaConf: unknown key, wrong type
        cause = e.__cause__ or e
        key = getattr(cause, "full_key", None)
        msg = str(cause).splitlines()[0]
        print(f"error: {key}: {msg}" if key else f"error: {msg}", file=sys.stderr)
        return 2
    try:
        run(cfg, argv)
    except (CalibrationError, DataError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except ImportError as e:
        print(f"error: calibrate.method={cfg.calibrate.method}: {e} (pip install '.[calibrate]')", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\n[calibrate] interrupted: nothing written", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
