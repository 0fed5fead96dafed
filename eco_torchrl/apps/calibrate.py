"""IDM calibrated on the training events: python -m eco_torchrl.calibrate [data=ngsim] [calibrate.method=cmaes|gradient]

Fits the six IDM parameters (v0, T, a, b, delta, s0) on ``splits.train`` of any data config
and reports the same objective on val and test: the gap and speed NRMSE of the IDM driven through the
env's update over every event, plus a collision penalty (``eco_torchrl/control/calibration.py``).

Methods:
- ``calibrate.method=cmaes`` (default): CMA-ES from the ``cmaes`` package over the
  parameters mapped linearly to [0, 1] within ``calibrate.bounds``; seeded by ``seed``; each
  generation's population is evaluated as one batch; progress printed per generation.
- ``calibrate.method=gradient``: Adam through the differentiable simulation. Parameters are
  x = lo + (hi - lo) * sigmoid(z), z unconstrained. Inside the fit the action bounds are a
  smooth clamp (a_min + softplus-blend, ``_soft_clamp``) so the gradient survives at the
  bounds; the collision penalty is piecewise constant (no gradient: the gap term drives the
  fit away from collisions). The reported errors always use the env's hard clamp.

Both start from the config's ``idm`` (the GA calibration of Zhu et al., ``params.IDMParams``' defaults).
Output: ``conf/idm/calibrated_<data.source>.yaml`` (or ``calibrate.out=<path>``), selectable
with ``idm=calibrated_<source>`` or as an extra row with ``python evaluate.py
'idm_extra=[calibrated_<source>]'``; and the run dir ``outputs/calibrate/<time>/`` (or
``hydra.run.dir=<dir>``) with ``metrics.json`` (parameters, train/val/test errors, time, method).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from ..control.calibration import CalibrationError, fit_cmaes, fit_gradient, summary
from ..data import build_splits
from ..params import PARAM_NAMES, IDMParams
from .common import EXIT_INTERRUPTED, compose_tool, fail, reported, tool, typed
from .config import CONF_DIR


def load_idm(name: str) -> IDMParams:
    """An IDM config by ``conf/idm/<name>.yaml`` name or by path to a .yaml file."""
    p = Path(name)
    if not (p.suffix in (".yaml", ".yml") and p.is_file()):
        p = Path(CONF_DIR) / "idm" / f"{name}.yaml"
    if not p.is_file():
        have = sorted(q.stem for q in (Path(CONF_DIR) / "idm").glob("*.yaml"))
        raise CalibrationError(f"no IDM config '{name}' (a .yaml path or one of: {', '.join(have)})")
    try:
        return IDMParams(**OmegaConf.to_container(OmegaConf.load(p)))
    except (TypeError, ValueError) as e:
        raise CalibrationError(f"{p}: {e}") from None


def platoon_driver(platoon) -> IDMParams:
    """The human drivers' IDM of a ``platoon`` config (``platoon.driver``: a conf/idm name or a .yaml path);
    a bad one ends the app with ``error: platoon.driver: <why>``."""
    with reported("platoon.driver"):
        return load_idm(platoon.driver)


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
def run(cfg, run_dir: Path, argv: list[str] | None = None, log=print) -> dict:
    """Fit, report and write: ``cfg`` the typed, checked config; ``run_dir`` gets metrics.json."""
    opts = cfg.calibrate
    torch.set_num_threads(int(opts.threads))
    torch.manual_seed(int(cfg.seed))
    splits = build_splits(cfg.data)
    log(
        f"[calibrate] {splits.describe()}; fitting IDM on train ({len(splits.train)} events, {splits.train.n_steps} steps)"
        f" with {opts.method}"
    )
    init = cfg.idm.tensor(dtype=torch.float64)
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
    write_idm_yaml(
        out,
        params,
        [
            f"IDM calibrated here on the training events: {cmd.strip()}",
            f"data: {splits.data}, split {splits.split}, train {len(splits.train)} events; method {opts.method};"
            f" objective J train {errors['train']['objective']:.5f}, val {errors['val']['objective']:.5f}"
            f" (J = mean gap NRMSE + {opts.w_speed:g} x speed NRMSE + {opts.collision_penalty:g} x collided share;"
            " eco_torchrl/control/calibration.py)",
        ],
    )
    rd = run_dir
    rd.mkdir(parents=True, exist_ok=True)
    result = {
        "data": splits.data,
        "split": splits.split,
        "method": opts.method,
        "command": cmd.strip(),
        "params": {k: getattr(params, k) for k in PARAM_NAMES},
        "init_params": {k: getattr(cfg.idm, k) for k in PARAM_NAMES},
        "errors": errors,
        "literature_errors": literature,
        "fit_seconds": fit_s,
        "objective": {"w_speed": opts.w_speed, "collision_penalty": opts.collision_penalty},
        "config_file": str(out),
        "history": history,
    }
    (rd / "metrics.json").write_text(json.dumps(result, indent=2))
    log("[calibrate] parameters: " + ", ".join(f"{k}={getattr(params, k):.4g}" for k in PARAM_NAMES))
    for name in ("train", "val", "test"):
        e, l_ = errors[name], literature[name]
        log(
            f"[calibrate] {name:5s} J {e['objective']:.5f} (literature {l_['objective']:.5f}); gap RMSE {e['gap_rmse_m']:.3f} m,"
            f" speed RMSE {e['v_rmse_ms']:.3f} m/s, collisions {e['collisions']}/{e['events']}"
        )
    log(
        f"[calibrate] fit took {fit_s:.1f} s; wrote {out} (select with idm={out.stem} or idm_extra=[{out.stem}])"
        f" and {rd / 'metrics.json'}"
    )
    return result


@tool
def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    raw, out = compose_tool("calibrate", argv)
    cfg = typed(raw)
    if cfg.calibrate.method == "cmaes":
        try:
            import cmaes  # noqa: F401  # optional: the calibrate/stress extra (cmaes)
        except ImportError as e:
            fail(f"calibrate.method=cmaes: {e} (pip install '.[calibrate]')")
    try:
        with reported():
            run(cfg, out, argv)
    except KeyboardInterrupt:
        print("\n[calibrate] interrupted: nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0
