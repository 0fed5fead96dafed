"""A trained policy from its checkpoint: the exported actor behind the observation pipeline it was
trained with, and the typed settings it was trained under."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from pathlib import Path

import torch
from tensordict import TensorDict

from ..params import AgentConfig, EnvConfig
from ..physics.observation import check_obs, obs_width
from .builders import action_spec_of, make_actor, make_policy
from .checkpoint import TrainingError, load_checkpoint
from .population import lone_actor_state


@dataclass
class TrainedWith:
    """What a checkpoint says about its training: the agent and env settings, and the file."""

    agent: AgentConfig
    env: EnvConfig
    path: Path


def _typed(cls, saved: dict, **defaults):
    known = {f.name for f in fields(cls)}
    return cls(**{**defaults, **{k: v for k, v in (saved or {}).items() if k in known}})


PRETRAINED = Path(__file__).resolve().parents[1] / "pretrained" / "ecofollower.json"
PRETRAINED_FORMAT = "eco_torchrl-policy-1"


def save_pretrained(path: str | Path, out: str | Path, about: dict) -> Path:
    """The policy of checkpoint ``path`` (a run dir: its best.pt) as a small JSON file, no pickle: the
    training config's agent and env, the observation normalisation and the exported actor's weights (float32
    values, exact), with ``about`` (where it comes from, the numbers it gives)."""
    path = Path(path)
    s = load_checkpoint(path / "best.pt" if path.is_dir() else path)
    cfg = s["config"]
    actor = lone_actor_state(s["actor"])
    doc = {"format": PRETRAINED_FORMAT, "about": about,
           "config": {"agent": cfg.get("agent"), "env": cfg.get("env")},
           "obs_loc": s["obs_loc"].tolist(), "obs_scale": s["obs_scale"].tolist(),
           "actor": {k: {"shape": list(v.shape), "dtype": str(v.dtype).replace("torch.", ""),
                         "data": v.reshape(-1).tolist()} for k, v in actor.items()}}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc))
    return out


def _load_json(path: Path) -> dict:
    """A checkpoint-shaped dict from a ``save_pretrained`` file (plain JSON: nothing in it can run)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise TrainingError(f"{path}: not a readable policy file ({type(e).__name__})") from None
    if not isinstance(doc, dict) or doc.get("format") != PRETRAINED_FORMAT:
        raise TrainingError(f"{path}: not an eco_torchrl policy file (format {PRETRAINED_FORMAT} expected)")
    actor = {k: torch.tensor(v["data"], dtype=getattr(torch, v["dtype"])).reshape(v["shape"])
             for k, v in doc["actor"].items()}
    return {"config": doc["config"], "actor": actor, "obs_loc": torch.tensor(doc["obs_loc"]),
            "obs_scale": torch.tensor(doc["obs_scale"]), "about": doc.get("about", {})}


def load_policy(path: str | Path) -> tuple[torch.nn.Module, TrainedWith]:
    """(policy, what it was trained with) from a checkpoint written by train.py (a run dir means its
    best.pt). The policy is one TensorDict module from the raw observation to the action: the training
    observation pipeline (the gap range of ``agent.obs_gap_max``, none for checkpoints from before it
    existed, and the normalisation) and the actor (``builders.make_policy``). A bad file is a
    ``TrainingError`` naming it. ``pretrained`` is the policy shipped in the package (``PRETRAINED``);
    a ``.json`` path, a file of ``save_pretrained``."""
    path = PRETRAINED if str(path) == "pretrained" else Path(path)
    if path.is_dir():
        path = path / "best.pt"
    s = _load_json(path) if path.suffix == ".json" else load_checkpoint(path)
    saved = s["config"]
    try:
        # checkpoints from before the algorithm choice are DDPG's; from before the gap range: no range
        agent = _typed(AgentConfig, saved.get("agent"), algo="ddpg", obs_gap_max=math.inf)
        env = EnvConfig.merged(saved.get("env") or {})
        obs = (check_obs(env.obs, env.obs_past), int(env.obs_past))  # checkpoints from before env.obs: (v, gap, rel)
        width = obs_width(*obs)
        actor = make_actor(agent, width, action_spec_of(env))
        with torch.no_grad():
            actor(TensorDict({"observation": torch.zeros(1, 1, width)}, [1, 1]))
        actor.load_state_dict(lone_actor_state(s["actor"]))  # (checkpoints from before populations: [out, in])
    except Exception as e:  # a missing key, networks of another shape
        msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise TrainingError(f"{path}: not a policy checkpoint of eco_torchrl ({type(e).__name__}: {msg})") from None
    norm = (s["obs_loc"], s["obs_scale"]) if agent.obs_norm else (None, None)
    return make_policy(actor, *norm, gap_max=float(agent.obs_gap_max), obs=obs), TrainedWith(agent, env, path)
