"""python -m eco_torchrl.sumo {idm,policy} [Hydra overrides on conf/sumo.yaml]

    python -m eco_torchrl.sumo idm data=ngsim [sumo.step_method=both|euler|ballistic]
    python -m eco_torchrl.sumo policy data=ngsim checkpoint=<run dir or .pt> [safety=none]

``idm``: SUMO's IDM follower against the project's IDM on the same events, for each SUMO position
update and both project gap updates. ``policy``: a trained policy (behind the safety filter unless
``safety=none``) inside SUMO against the same policy in the project's env. Each run writes
``hydra.run.dir`` (default ``outputs/sumo/<time>/``): ``metrics.json``, ``table.md`` and
``timing.json`` (wall times, kept out of metrics.json so that it is deterministic). See
``eco_torchrl.sumo.cosim`` for the scenario.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import torch

from ..data import build_splits
from ..env.rollout import evaluate_policy, human_trajectories, idm_trajectories
from ..env.safety import filter_params
from ..evaluation.results import (
    evaluate_trajectories,
    is_paper_reference,
    markdown_table,
)
from ..params import SUMO_STEP_METHODS
from ..physics.platoon import humans_behind, simulate_behind
from ..rl.policy import load_policy
from ..sumo.cosim import (
    MATCHING_GAP_UPDATE,
    cosimulate,
    deviation_table,
    follower_vtype,
    lead_speed_error,
    policy_controller,
    sumo_backend,
    sumo_tool,
    sumo_version,
    trajectory_deviation,
)
from .calibrate import platoon_driver
from .common import EXIT_INTERRUPTED, compose_tool, fail, reported, tool, typed


def _prepare(cfg):
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    with reported():
        splits = build_splits(cfg.data)
        es = splits.get(cfg.split)
    print(
        f"[eco_torchrl.sumo] {splits.describe()}; '{cfg.split}': {len(es)} events, {es.n_steps} steps; {sumo_version()}"
    )
    return splits, es


def _methods(cfg) -> list[str]:
    m = str(cfg.sumo.step_method)
    return list(SUMO_STEP_METHODS) if m == "both" else [m]


def run_idm_check(cfg, out: Path) -> dict:
    """SUMO's IDM follower against the project's IDM (``env.rollout.idm_trajectories``, float64,
    no safety layer) on the same events, for each SUMO position update and both project gap updates."""
    splits, es = _prepare(cfg)
    p = cfg.idm
    project = {
        gu: idm_trajectories(es, p, dataclasses.replace(cfg.env, gap_update=gu)) for gu in ("trapezoid", "forward")
    }
    trajs = {"human": human_trajectories(es, cfg.env.dt), "idm": project[str(cfg.env.gap_update)]}
    deviation, lead_err, timing = {}, {}, {}
    for m in _methods(cfg):
        t0 = time.perf_counter()
        tr = cosimulate(
            es,
            cfg.env,
            p,
            m,
            road_length=cfg.sumo.road_length,
            use_libsumo=cfg.sumo.use_libsumo,
            progress_every=cfg.sumo.progress_every,
            emergency_decel=cfg.sumo.emergency_decel,
        )
        timing[f"idm_sumo_{m}_s"] = round(time.perf_counter() - t0, 2)
        trajs[f"idm (SUMO, {m})"] = tr
        lead_err[m] = lead_speed_error(tr)
        for gu, pt in project.items():
            deviation[f"SUMO {m} vs project IDM, gap_update={gu}"] = trajectory_deviation(tr, pt)
    result = evaluate_trajectories(
        trajs,
        cfg.env,
        es,
        splits.data,
        splits.split,
        paper_reference=is_paper_reference(splits.split, splits.data, cfg.split),
        safety=False,
    )
    result.update(
        mode="idm",
        sumo_version=sumo_version(),
        deviation=deviation,
        lead_speed_abs_max=lead_err,
        matching_gap_update=MATCHING_GAP_UPDATE,
        sumo_follower_vtype=follower_vtype(p, cfg.env, cfg.sumo.emergency_decel),
    )
    return _finish(out, result, timing)


def run_policy_check(cfg, out: Path) -> dict:
    """A trained policy (behind the safety filter unless ``safety=none``) inside SUMO against the
    same policy in the project's env, on the same events."""
    methods = _methods(cfg)
    with reported("checkpoint"):
        policy, trained = load_policy(cfg.checkpoint)
    if (trained.env.a_min, trained.env.a_max) != (cfg.env.a_min, cfg.env.a_max):
        print(
            f"[eco_torchrl.sumo] note: the policy was trained with action bounds [{trained.env.a_min}, {trained.env.a_max}]"
        )
    splits, es = _prepare(cfg)
    safety = filter_params(cfg.safety)
    t0 = time.perf_counter()
    env_traj = evaluate_policy(policy, es, cfg.env, cfg.reward, safety=safety)
    timing = {"policy_env_s": round(time.perf_counter() - t0, 2)}
    trajs = {"human": human_trajectories(es, cfg.env.dt), "ecofollower (env)": env_traj}
    control = policy_controller(policy, safety, cfg.env)
    v_floor = 0.0 if safety is not None else float(cfg.env.v_min)  # the env's floor, behind the filter or not
    deviation, lead_err = {}, {}
    with reported("platoon.pattern"):
        k = humans_behind(cfg.platoon.pattern)
    behind = None
    if k:  # SUMO's IDM drivers behind the policy car, against the project's behind it
        behind = (k, platoon_driver(cfg.platoon), float(cfg.platoon.b_max))
        env_behind = simulate_behind(
            env_traj["v"], env_traj["length"], k, cfg.platoon, behind[1], float(cfg.env.dt), str(cfg.env.gap_update)
        )
    for m in methods:
        t0 = time.perf_counter()
        tr = cosimulate(
            es,
            cfg.env,
            cfg.idm,
            m,
            controller=control,
            v_floor=v_floor,
            road_length=cfg.sumo.road_length,
            use_libsumo=cfg.sumo.use_libsumo,
            progress_every=cfg.sumo.progress_every,
            behind=behind,
        )
        timing[f"policy_sumo_{m}_s"] = round(time.perf_counter() - t0, 2)
        trajs[f"ecofollower (SUMO, {m})"] = tr
        lead_err[m] = lead_speed_error(tr)
        deviation[f"policy: SUMO {m} vs env (gap_update={cfg.env.gap_update})"] = trajectory_deviation(tr, env_traj)
        if k:
            own = simulate_behind(
                tr["v"], tr["length"], k, cfg.platoon, behind[1], float(cfg.env.dt), MATCHING_GAP_UPDATE[m]
            )
            deviation[f"{k} drivers behind: SUMO {m} vs the project's behind the SUMO car"] = behind_deviation(tr, own)
            deviation[f"{k} drivers behind: SUMO {m} vs the env's string"] = behind_deviation(tr, env_behind)
    result = evaluate_trajectories(
        trajs,
        cfg.env,
        es,
        splits.data,
        splits.split,
        paper_reference=is_paper_reference(splits.split, splits.data, cfg.split),
        safety=safety is not None,
    )
    result.update(
        mode="policy",
        checkpoint=str(cfg.checkpoint),
        safety=safety is not None,
        sumo_version=sumo_version(),
        deviation=deviation,
        lead_speed_abs_max=lead_err,
    )
    return _finish(out, result, timing)


def behind_deviation(tr: dict, project: dict) -> dict:
    """``trajectory_deviation`` of the drivers behind (SUMO's ``behind_v``/``behind_gap`` against the
    project's ``v``/``gap`` [N, k, T]), every driver as a row of its own."""
    k = tr["behind_v"].shape[1]

    def rows(v, gap):
        return {"v": v.flatten(0, 1), "gap": gap.flatten(0, 1), "length": tr["length"].repeat_interleave(k)}

    return trajectory_deviation(rows(tr["behind_v"], tr["behind_gap"]), rows(project["v"], project["gap"]))


def _finish(out: Path, result: dict, timing: dict) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(result) + "\nTrajectory deviation (follower, over every state of every event):\n\n"
    table += deviation_table(result["deviation"])
    table += (
        "\nLeader speed, realised in SUMO - recorded, max |error| (m/s): "
        + ", ".join(f"{m}: {e:.2e}" for m, e in result["lead_speed_abs_max"].items())
        + "\n"
    )
    (out / "metrics.json").write_text(json.dumps(result, indent=2, allow_nan=True))
    (out / "table.md").write_text(table)
    (out / "timing.json").write_text(json.dumps(timing, indent=2))
    print(table)
    print(f"[eco_torchrl.sumo] wall times (s): {timing}")
    print(f"[eco_torchrl.sumo] wrote {out / 'metrics.json'}, table.md, timing.json")
    sys.stdout.flush()
    return result


@tool
def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    mode, overrides = argv[0], argv[1:]
    if mode not in ("idm", "policy"):
        fail(f"mode: unknown command '{mode}' (choose idm or policy)")
    raw, out = compose_tool("sumo", overrides + [f"mode={mode}"])  # the config first: a bad input says so
    cfg = typed(raw)
    with reported("sumo"):
        sumo_backend()
        sumo_tool("netconvert")
    try:
        with reported("sumo"):
            (run_idm_check if mode == "idm" else run_policy_check)(cfg, out)
    except KeyboardInterrupt:
        print("\n[eco_torchrl.sumo] interrupted: nothing written (a run takes about a minute; start it again)")
        return EXIT_INTERRUPTED
    return 0
