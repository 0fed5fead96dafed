"""Evaluation: trajectories of every model on the same events, Table-1 metrics, metrics.json + table.md."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from .data import EventSet
from .physics import IDMParams, idm_acceleration, simulate
from .physics.metrics import (STALL_MARGIN, STALL_MIN_S, STALL_SPEED, compare_to_reference, public, step_masks,
                              trajectory_metrics)

PAPER_TABLE1 = {  # Zhong et al., medians on the 403 test events
    "EcoFollower (paper)": {"ttc_median": 11.399, "jerk_median": 0.377, "headway_median": 1.393, "fuel_median": 0.86},
    "IDM (paper)": {"ttc_median": 14.788, "jerk_median": 1.187, "headway_median": 0.503, "fuel_median": 0.87},
    "ground truth (paper)": {"ttc_median": 4.625, "jerk_median": 0.676, "headway_median": 1.476, "fuel_median": 0.96},
}


def human_trajectories(es: EventSet, dt: float = 0.1) -> dict[str, torch.Tensor]:
    td = es.td
    return {"v": td["v"], "gap": td["gap"], "rel": td["rel"], "accel": es.human_accel(dt), "length": es.length}


def idm_trajectories(es: EventSet, p: IDMParams, env_cfg) -> dict[str, torch.Tensor]:
    """IDM simulated with the pure batched simulator (the env runs the same update)."""
    td = es.td
    out = simulate(
        td["gap"][:, 0],
        td["v"][:, 0],
        td["v_lead"],
        es.length,
        lambda v, g, r: idm_acceleration(v, g, r, p),
        dt=env_cfg.dt,
        v_min=env_cfg.v_min,
        a_min=env_cfg.a_min,
        a_max=env_cfg.a_max,
        gap_update=env_cfg.gap_update,
    )
    out["length"] = es.length
    return out


def metrics_of(traj: dict[str, torch.Tensor], env_cfg) -> dict:
    """Table-1 metrics of recorded trajectories (with the safety filter's counts when recorded)."""
    return trajectory_metrics(
        traj["v"], traj["gap"], traj["rel"], traj["accel"], traj["length"],
        dt=env_cfg.dt, fuel_a_min=env_cfg.fuel_a_min, fuel_a_max=env_cfg.fuel_a_max,
        shield_active=traj.get("shield_active"), emergency_brake=traj.get("emergency_brake"),
        a_emergency=env_cfg.a_emergency, gap_update=env_cfg.gap_update,
    )


def evaluate_trajectories(trajs: dict[str, dict], env_cfg, es: EventSet, data: str, split: str,
                          paper_reference: bool = False, safety: bool | None = None) -> dict:
    """``trajs`` maps model name -> trajectories on ``es``; must include ``human``.
    ``paper_reference``: the events are the paper's 403 test events (table.md then quotes the
    paper's rows); ``safety``: whether the controlled models ran behind the safety filter."""
    models = {name: metrics_of(t, env_cfg) for name, t in trajs.items()}
    models = with_oracle_share({k: public(m) for k, m in compare_to_reference(models, "human").items()})
    out = {"data": data, "split": split, "n_events": len(es), "n_steps": es.n_steps, "models": models,
           "paper_reference": bool(paper_reference)}
    if safety is not None:
        out["safety"] = bool(safety)
    return out


def with_oracle_share(models: dict[str, dict]) -> dict[str, dict]:
    """With an ``oracle`` row: every row's fuel_saving_share_of_oracle = its fuel saving vs the
    humans divided by the oracle's (same events, same steps)."""
    if "oracle" not in models:
        return models
    ref = models["oracle"]["fuel_saving_vs_human_pct"]
    return {k: {**m, "fuel_saving_share_of_oracle": m["fuel_saving_vs_human_pct"] / ref if ref else float("nan")}
            for k, m in models.items()}


COLUMNS = [
    ("ttc_median", "TTC med (s)", 3),
    ("headway_median", "headway med (s)", 3),
    ("headway_mean", "headway mean (s)", 3),
    ("jerk_median", "jerk med (m/s^3)", 3),
    ("jerk_mean", "jerk mean (m/s^3)", 3),
    ("fuel_median", "fuel med (mL/s)", 3),
    ("fuel_mean", "fuel mean (mL/s)", 3),
    ("fuel_per_km_ml", "fuel (mL/km)", 1),
    ("fuel_saving_vs_human_pct", "fuel saving vs human (%)", 2),
    ("fuel_per_km_saving_vs_human_pct", "fuel/km saving (%)", 2),
    ("distance_gap_vs_human_pct", "distance vs human (%)", 2),
    ("distance_gap_vs_leader_pct", "distance vs leader (%)", 2),
    ("stall_frac", "stall share (%)", 3),
    ("stalled_events", "stalled events", 0),
    ("fuel_saving_share_of_oracle", "share of oracle saving", 3),
    ("collisions", "collisions", 0),
    ("events_compared", "events compared", 0),
    ("shield_active_frac", "shield active (%)", 3),
    ("emergency_brake_steps", "emergency steps", 0),
]


def _fmt(x, nd):
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return f"{x:.{nd}f}" if nd else f"{int(x)}"


def markdown_table(result: dict) -> str:
    has_share = any("fuel_saving_share_of_oracle" in m for m in result["models"].values())
    cols = [c for c in COLUMNS if has_share or c[0] != "fuel_saving_share_of_oracle"]
    head = "| model | " + " | ".join(c[1] for c in cols) + " |"
    shield = {True: " Controlled models ran behind the safety filter.", False: " No safety filter."}
    lines = [
        f"Data: {result['data']}, split: {result['split']}, {result['n_events']} events, {result.get('n_steps', '?')} steps."
        + shield.get(result.get("safety"), ""),
        "",
        head,
        "|" + "---|" * (len(cols) + 1),
    ]
    crashed, stalled = [], []
    for name, m in result["models"].items():
        label = name
        if m.get("collisions", 0):
            label = f"{name} (COLLIDED)"
            crashed.append(name)
        if m.get("stalled_events", 0):
            label = f"{label} (STALLED)"
            stalled.append(name)
        row = {k: (100.0 * m[k] if k in ("shield_active_frac", "stall_frac") and k in m else m.get(k)) for k, _, _ in cols}
        lines.append(f"| {label} | " + " | ".join(_fmt(row[k], nd) for k, _, nd in cols) + " |")
    if result.get("paper_reference"):
        for name, m in PAPER_TABLE1.items():
            lines.append(f"| {name} | " + " | ".join(_fmt(m.get(k), nd) for k, _, nd in cols) + " |")
    if crashed:
        lines += ["", f"COLLIDED: {', '.join(crashed)} had collisions. Every saving compares only the events "
                  "that the model and the human both completed ('events compared'); the raw fuel of the "
                  "collided events is left out of the savings, never counted as one."]
    if stalled:
        lines += ["", f"STALLED: {', '.join(stalled)} stood still in a free lane for at least "
                  f"{STALL_MIN_S:g} s in some events (below {STALL_SPEED:g} m/s while the leader moved and the gap "
                  f"exceeded the safety rule's by {STALL_MARGIN:g} m): its fuel saving is partly not driving."]
    from .fuel_report import markdown_fuel_tables

    return "\n".join(lines) + "\n" + markdown_fuel_tables(result)


def write_outputs(run_dir: str | Path, result: dict) -> Path:
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "metrics.json").write_text(json.dumps(result, indent=2, allow_nan=True))
    (run_dir / "table.md").write_text(markdown_table(result))
    return run_dir / "metrics.json"


def eval_env(es: EventSet, env_cfg, reward_cfg=None, shielded: bool = False):
    """An eval-mode env that walks every event of ``es`` once and records the trajectories."""
    from .env import CarFollowingEnv

    B = min(int(env_cfg.eval_batch), len(es))
    return CarFollowingEnv(es, reward_cfg, env_cfg, batch_size=B, mode="eval", record=True, shielded=shielded)


@torch.no_grad()
def env_trajectories(es: EventSet, policy, env_cfg, reward_cfg=None, env=None, safety=None) -> dict[str, torch.Tensor]:
    """Drive ``policy`` (a TensorDict module) through the batched env over every event of ``es`` once
    (``env``: an eval-mode env with ``record=True``, possibly transformed; default: built here).
    ``safety`` (SafetyParams or None): put the policy behind the safety filter."""
    from .env.safety import shield

    if env is None:
        env = eval_env(es, env_cfg, reward_cfg, shielded=safety is not None)
    policy = shield(policy, safety, env_cfg)
    td = env.reset()
    max_steps = int(es.length.max()) * (len(es) // env.batch_size[0] + 2)
    for _ in range(max_steps):
        if env.all_done:
            break
        td = policy(td)
        _, td = env.step_and_maybe_reset(td)
    else:
        raise RuntimeError("evaluation did not finish every event")
    return dict(env.recorded)


def reward_per_step(traj: dict[str, torch.Tensor]) -> float:
    """Mean env reward over all steps of recorded trajectories (the agent's own objective)."""
    _, step_mask, _ = step_masks(traj["length"], traj["reward"].shape[1])
    return float(traj["reward"][step_mask].double().mean())


def replay_env_cfg(env_cfg):
    """Env settings under which replaying the recorded accelerations reproduces the recorded data:
    no action clamp, no speed floor, and the data files' gap convention (gap' = gap + dt*rel')."""
    from omegaconf import OmegaConf

    c = OmegaConf.to_container(env_cfg, resolve=True) if not isinstance(env_cfg, dict) else dict(env_cfg)
    c.update(a_min=-100.0, a_max=100.0, v_min=0.0, gap_update="forward")
    return OmegaConf.create(c)


def model_trajectories(name: str, es: EventSet, env_cfg, reward_cfg=None, idm: IDMParams | None = None, safety=None,
                       policy=None):
    """Trajectories of a model driven through the batched env: the ``human`` replay, ``idm``, or any
    other name with ``policy`` (a TensorDict module from raw observation to action, e.g. the policy
    of ``load_policy``; run deterministically). ``safety``: the safety layer for controlled models
    (the human replay is the record, never filtered)."""
    from .env import human_policy, idm_policy

    if policy is not None:
        return evaluate_policy(policy, es, env_cfg, reward_cfg, safety=safety)
    if name == "human":
        return env_trajectories(es, human_policy(es, env_cfg.dt), replay_env_cfg(env_cfg), reward_cfg)
    if name == "idm":
        return env_trajectories(es, idm_policy(idm or IDMParams()), env_cfg, reward_cfg, safety=safety)
    raise ValueError(f"unknown baseline '{name}' (human or idm; a trained model needs policy=)")


@torch.no_grad()
def evaluate_policy(policy, es: EventSet, env_cfg, reward_cfg=None, safety=None) -> dict:
    """A policy (raw observation -> action) run deterministically over every event of ``es``,
    behind the safety filter when ``safety`` is given."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return env_trajectories(es, policy, env_cfg, reward_cfg, safety=safety)


def load_policy(path: str | Path):
    """(policy, training config) from a checkpoint written by train.py (a run dir means its
    best.pt): the policy is one TensorDict module, the training observation pipeline (the gap range of
    ``agent.obs_gap_max``, none for checkpoints from before it, and the normalisation) and the actor
    (``builders.make_policy``). A bad file is a ``TrainingError`` naming it."""
    from omegaconf import OmegaConf
    from tensordict import TensorDict

    from .builders import action_spec_of, gap_range_of, make_actor, make_policy
    from .checkpoint import TrainingError, load_checkpoint
    from .env import CarFollowingEnv

    path = Path(path)
    if path.is_dir():
        path = path / "best.pt"
    s = load_checkpoint(path)
    tcfg = OmegaConf.create(s["config"])
    try:
        actor = make_actor(tcfg.agent if "algo" in tcfg.agent else OmegaConf.merge(tcfg.agent, {"algo": "ddpg"}),
                           CarFollowingEnv.OBS_DIM, action_spec_of(tcfg.env))
        with torch.no_grad():
            actor(TensorDict({"observation": torch.zeros(1, CarFollowingEnv.OBS_DIM)}, [1]))
        actor.load_state_dict(s["actor"])
    except Exception as e:  # a missing key, networks of another shape
        msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise TrainingError(f"{path}: not a policy checkpoint of eco_torchrl ({type(e).__name__}: {msg})") from None
    norm = (s["obs_loc"], s["obs_scale"]) if tcfg.agent.obs_norm else (None, None)
    return make_policy(actor, *norm, gap_max=gap_range_of(tcfg.agent)), tcfg
