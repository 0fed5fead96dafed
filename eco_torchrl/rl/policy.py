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
from ..physics.observation import ObsSpec
from .builders import action_spec_of, make_actor, make_policy
from .checkpoint import TrainingError, load_checkpoint
from .population import lone_actor_state, stacked_state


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
    return write_policy(out, cfg.get("agent"), cfg.get("env"), s["obs_loc"], s["obs_scale"], s["actor"], about)


def write_policy(out: str | Path, agent: dict, env: dict, loc, scale, actor: dict, about: dict) -> Path:
    """A policy file (``PRETRAINED_FORMAT``, what ``load_policy`` reads from a ``.json``): the agent and env
    settings as plain data, the normalisation, the actor's state dict (``make_actor``'s, either format)."""
    actor = lone_actor_state(actor)
    doc = {
        "format": PRETRAINED_FORMAT,
        "about": about,
        "config": {"agent": agent, "env": env},
        "obs_loc": torch.as_tensor(loc).tolist(),
        "obs_scale": torch.as_tensor(scale).tolist(),
        "actor": {
            k: {"shape": list(v.shape), "dtype": str(v.dtype).replace("torch.", ""), "data": v.reshape(-1).tolist()}
            for k, v in actor.items()
        },
    }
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
    actor = {
        k: torch.tensor(v["data"], dtype=getattr(torch, v["dtype"])).reshape(v["shape"])
        for k, v in doc["actor"].items()
    }
    return {
        "config": doc["config"],
        "actor": actor,
        "obs_loc": torch.tensor(doc["obs_loc"]),
        "obs_scale": torch.tensor(doc["obs_scale"]),
        "about": doc.get("about", {}),
    }


def _read(path) -> tuple[dict, AgentConfig, EnvConfig, tuple, Path]:
    """(the checkpoint-shaped dict, its agent and env settings, its observation spec, its file) of a
    policy path (``load_policy``'s)."""
    path = PRETRAINED if str(path) == "pretrained" else Path(path)
    if path.is_dir():
        path = path / "best.pt"
    s = _load_json(path) if path.suffix == ".json" else load_checkpoint(path)
    saved = s["config"]
    try:
        # checkpoints from before the algorithm choice are DDPG's; from before the gap range: no range
        agent = _typed(AgentConfig, saved.get("agent"), algo="ddpg", obs_gap_max=math.inf)
        env = EnvConfig.merged(saved.get("env") or {})
        obs = ObsSpec.of(env)  # checkpoints from before env.obs: (v, gap, rel); before the preview: none
    except Exception as e:
        raise _not_a_policy(path, e) from None
    return s, agent, env, obs, path


def _not_a_policy(path, e) -> TrainingError:
    msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
    return TrainingError(f"{path}: not a policy checkpoint of eco_torchrl ({type(e).__name__}: {msg})")


def load_policy(path: str | Path) -> tuple[torch.nn.Module, TrainedWith]:
    """(policy, what it was trained with) from a checkpoint written by train.py (a run dir means its
    best.pt). The policy is one TensorDict module from the raw observation to the action: the training
    observation pipeline (the gap range of ``agent.obs_gap_max``, none for checkpoints from before it
    existed, and the normalisation) and the actor (``builders.make_policy``). A bad file is a
    ``TrainingError`` naming it. ``pretrained`` is the policy shipped in the package (``PRETRAINED``);
    a ``.json`` path, a file of ``save_pretrained``."""
    policy, trained = load_policies([path])
    return policy, trained[0]


def load_policies(paths: list) -> tuple[torch.nn.Module, list[TrainedWith]]:
    """The policies of ``paths`` (each as ``load_policy`` reads it) as one population policy of
    ``len(paths)`` stacked members (``policy.replicas``; one path: exactly ``load_policy``'s), which drives
    every event once per member in one env batch (``env.rollout.env_trajectories``). The policies must
    share what the batch shares: the algorithm, the network widths, the observation and its pipeline, the
    action bounds (a population's members do); else a ``TrainingError`` (a bad file: one naming it)."""
    if not paths:
        raise ValueError("load_policies needs at least one policy path")
    read = [_read(p) for p in paths]
    for s, a, e, o, path in read:  # each alone first: a bad file is named
        try:
            _actor(a, o.width, e, [s["actor"]])
        except Exception as ex:  # a missing key, networks of another shape
            raise _not_a_policy(path, ex) from None
    s0, agent, env, obs, path0 = read[0]

    def shared(a, e, o):
        return (a.algo, list(a.actor_hidden), a.obs_norm, float(a.obs_gap_max), o, e.a_min, e.a_max)

    for s, a, e, o, path in read[1:]:
        if shared(a, e, o) != shared(agent, env, obs) or (
            a.obs_norm
            and not (torch.equal(s["obs_loc"], s0["obs_loc"]) and torch.equal(s["obs_scale"], s0["obs_scale"]))
        ):
            raise TrainingError(
                f"{path}: cannot drive in one batch with {path0} (another algorithm, network "
                "width, observation, observation normalisation or action bounds)"
            )
    actor = _actor(agent, obs.width, env, [s["actor"] for s, *_ in read])
    norm = (s0["obs_loc"], s0["obs_scale"]) if agent.obs_norm else (None, None)
    policy = make_policy(actor, *norm, gap_max=float(agent.obs_gap_max), obs=obs, members=len(read))
    return policy, [TrainedWith(a, e, path) for _, a, e, _, path in read]


def _actor(agent: AgentConfig, width: int, env: EnvConfig, states: list):
    """The actor of ``len(states)`` stacked members with the checkpoints' actor ``states`` (the
    unstacked format holds a lone network's [out, in] tensors)."""
    k = len(states)
    actor = make_actor(agent, width, action_spec_of(env), k)
    with torch.no_grad():
        actor(TensorDict({"observation": torch.zeros(k, 1, width)}, [k, 1]))
    actor.load_state_dict(stacked_state([lone_actor_state(x) for x in states]))
    return actor
