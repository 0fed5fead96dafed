"""Rollouts: every model driven through the batched env over the same events (the human replay, IDM,
any TensorDict policy, behind the safety filter or not), and the Table-1 metrics of a trajectory.

A trajectory is a dict of [N, T] tensors (``v, gap, rel, accel`` (realised), ``accel_cmd``, ``reward``,
the safety filter's flags, ...) and ``length`` [N], as ``CarFollowingEnv.recorded`` holds them."""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..data import EventSet
from ..data.events import stack
from ..params import EnvConfig
from ..physics import IDMParams, idm_acceleration, simulate
from ..physics.avoidability import classify_collisions
from ..physics.metrics import step_masks, trajectory_metrics
from .car_following import CarFollowingEnv
from .plan import tensor_plan
from .policies import human_policy, idm_policy
from .safety import with_safety_filter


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
        traj["v"],
        traj["gap"],
        traj["rel"],
        traj["accel"],
        traj["length"],
        dt=env_cfg.dt,
        fuel_a_min=env_cfg.fuel_a_min,
        fuel_a_max=env_cfg.fuel_a_max,
        shield_active=traj.get("shield_active"),
        emergency_brake=traj.get("emergency_brake"),
        a_emergency=env_cfg.a_emergency,
        gap_update=env_cfg.gap_update,
    )


def classify(traj: dict[str, torch.Tensor], es: EventSet, env_cfg) -> dict[str, torch.Tensor]:
    """Each event's collision and whether it was avoidable (``physics/avoidability.py``), of trajectories
    driven over ``es``."""
    return classify_collisions(
        traj["v"],
        traj["gap"],
        traj["rel"],
        traj["length"],
        es.length,
        es.td["v_lead"],
        es.td["lead_jump"],
        float(env_cfg.a_emergency),
        float(env_cfg.dt),
        str(env_cfg.gap_update),
    )


def eval_env(
    es: EventSet,
    env_cfg,
    reward_cfg=None,
    safety_filter: bool = False,
    replicas: int = 1,
    device="cpu",
):
    """An eval-mode env that walks every event of ``es`` once (per replica; ``reward_cfg``: one config, or
    one per replica) and records the trajectories."""
    B = min(int(env_cfg.eval_batch), len(es))
    return CarFollowingEnv(
        es,
        reward_cfg,
        env_cfg,
        batch_size=B,
        mode="eval",
        record=True,
        safety_filter=safety_filter,
        replicas=replicas,
        device=device,
    )


def policy_device(policy) -> torch.device:
    """Where a policy's weights are (the cpu for one without any: IDM, a replay)."""
    params = policy.parameters() if isinstance(policy, torch.nn.Module) else ()
    return next(iter(params), torch.empty(0)).device


class ReplicaPolicies(TensorDictModuleBase):
    """Several policies in one env batch: ``parts`` [(policy, replicas)], each driving the slots of its
    replicas (contiguous and replica-major, as the env lays out its replicas), so that rows which share a
    step share one batch (IDM beside a population's members). ``replicas`` is their total; ``obs_spec`` the
    one of the policies that carry one (they must agree). Each slot's action is its own policy's, as if it
    had been driven alone."""

    def __init__(self, parts: list):
        super().__init__()
        self.policies = nn.ModuleList([p for p, _ in parts])
        self.counts = [int(r) for _, r in parts]
        self.replicas = sum(self.counts)
        specs = [s for s in (getattr(p, "obs_spec", None) for p, _ in parts) if s is not None]
        if any(s != specs[0] for s in specs):
            raise ValueError("ReplicaPolicies: the policies observe different things; drive them apart")
        if specs:
            self.obs_spec = specs[0]
        self.in_keys = list(dict.fromkeys(k for p, _ in parts for k in p.in_keys))
        self.out_keys = ["action"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        per, start, actions = td.batch_size[0] // self.replicas, 0, []
        for policy, r in zip(self.policies, self.counts):  # (the entries it reads, then its rows: no other entry cut)
            actions.append(policy(td.select(*policy.in_keys)[start : start + r * per]).get("action"))
            start += r * per
        td.set("action", torch.cat(actions))
        return td

    def tensor_plan(self):
        """``forward`` over a dict of tensors (``env.plan``; None when one of the policies has no plan)."""
        plans = [tensor_plan(p) for p in self.policies]
        if any(p is None for p in plans):
            return None
        parts = list(zip(plans, [list(p.in_keys) for p in self.policies], self.counts))

        def plan(d: dict) -> None:
            per, start, actions = next(iter(d.values())).shape[0] // self.replicas, 0, []
            for p, keys, r in parts:
                sub = {k: d[k][start : start + r * per] for k in keys}
                p(sub)
                actions.append(sub["action"])
                start += r * per
            d["action"] = torch.cat(actions)

        return plan


def split_replicas(traj: dict[str, torch.Tensor], replicas: int) -> list[dict[str, torch.Tensor]]:
    """Trajectories of R replicas (R x N rows, replica-major) as one dict of [N, T] per replica."""
    parts = {k: v.chunk(replicas) for k, v in traj.items()}
    return [{k: c[r] for k, c in parts.items()} for r in range(replicas)]


@torch.no_grad()
def env_trajectories(es: EventSet, policy, env_cfg, reward_cfg=None, env=None, safety=None) -> dict[str, torch.Tensor]:
    """Drive ``policy`` (a TensorDict module) through the batched env over every event of ``es`` once
    (``env``: an eval-mode env with ``record=True``, possibly transformed; default: built here).
    ``safety`` (SafetyParams or None): put the policy behind the safety filter. A policy of R stacked
    networks (``policy.replicas``, a population's) drives every event once per network, in R env
    replicas (``reward_cfg``: one config, or one per replica): R x N rows, replica-major
    (``split_replicas`` splits them)."""
    if env is None:  # on the policy's device
        env = eval_env(
            es,
            env_cfg,
            reward_cfg,
            safety_filter=safety is not None,
            replicas=getattr(policy, "replicas", 1),
            device=policy_device(policy),
        )
    policy = with_safety_filter(policy, safety, env_cfg)
    max_steps = int(es.length.max()) * (len(es) // env.batch_size[0] + 2)
    if isinstance(env, CarFollowingEnv) and env.inputs_of(policy) is not None:  # the env's own loop
        if not env.drive(policy, max_steps):
            raise RuntimeError("evaluation did not finish every event")
        return {k: v.cpu().contiguous() for k, v in env.recorded.items()}
    td = env.reset()
    for _ in range(max_steps):
        if env.all_done:
            break
        td = policy(td)
        _, td = env.step_and_maybe_reset(td)
    else:
        raise RuntimeError("evaluation did not finish every event")
    return {k: v.cpu().contiguous() for k, v in env.recorded.items()}


# events whose per-step work costs what one env step costs whatever its batch (the TensorDict and Python
# overhead); it decides when stepping a short set with a long one beats stepping it alone. ``python -m
# eco_torchrl.bench env --profile`` on a 2-core CPU: 0.30 ms per step at B = 1, 0.54 ms at B = 1,024, so
# about 1,300 events (about 850 on a slower machine of the same kind); a GPU's would be far more
STEP_OVERHEAD_EVENTS = 500


def length_groups(sets: dict[str, EventSet], replicas: int = 1, overhead: float = STEP_OVERHEAD_EVENTS) -> list:
    """The sets' names in the groups that share an env batch, shortest first. A batch steps as long as its
    longest event and a step costs about (``overhead`` + its rows) units, so a set of T steps joins the
    group of the shorter ones (B rows, ``replicas`` x their events, over T' steps) when stepping them T - T'
    more steps costs less than their own T' steps' overhead: B (T - T') < ``overhead`` x T'."""
    groups: list[list[str]] = []
    steps = {n: sets[n].td["v"].shape[1] for n in sets}
    for name in sorted(sets, key=lambda n: steps[n]):
        if groups:
            rows = replicas * sum(len(sets[n]) for n in groups[-1])
            longest = max(steps[n] for n in groups[-1])
            if rows * (steps[name] - longest) < overhead * longest:
                groups[-1].append(name)
                continue
        groups.append([name])
    return groups


def drive_together(drive, sets: dict[str, EventSet], replicas: int = 1) -> dict[str, dict]:
    """Each set's trajectories (by name, in the order of ``sets``), ``drive(events) -> trajectories`` called
    once per group of sets that share an env batch (``length_groups``) on the group's events stacked
    (``data.events.stack``), each set's rows and steps cut out of its group's. ``drive`` may return
    ``replicas`` x N rows, replica-major (a population's members), as ``env_trajectories`` does."""
    out = {}
    for group in length_groups(sets, replicas):
        if len(group) == 1:  # a set alone: driven as it is
            out[group[0]] = drive(sets[group[0]])
            continue
        merged, spans = stack([sets[n] for n in group])
        traj, N = drive(merged), len(merged)
        R = traj["length"].shape[0] // N
        for n, (a, b) in zip(group, spans):
            T = sets[n].td["v"].shape[1]
            rows = torch.cat([torch.arange(a, b) + r * N for r in range(R)])
            out[n] = {k: (v[rows, :T] if v.ndim > 1 else v[rows]).contiguous() for k, v in traj.items()}
    return {n: out[n] for n in sets}


def one_batch(env_cfg, n: int) -> EnvConfig:
    """``env_cfg`` (EnvConfig or a mapping of its fields) with an evaluation batch of ``n`` events: every
    event of a set of n driven in one env batch."""
    return dataclasses.replace(EnvConfig.merged(env_cfg), eval_batch=int(n))


def reward_per_step(traj: dict[str, torch.Tensor]) -> float:
    """Mean env reward over all steps of recorded trajectories (the agent's own objective)."""
    _, step_mask, _ = step_masks(traj["length"], traj["reward"].shape[1])
    return float(traj["reward"][step_mask].double().mean())


def replay_env_cfg(env_cfg) -> EnvConfig:
    """Env settings under which replaying the recorded accelerations reproduces the recorded data:
    no action clamp, no speed floor, and the data files' gap convention (gap' = gap + dt*rel')."""
    return dataclasses.replace(EnvConfig.merged(env_cfg), a_min=-100.0, a_max=100.0, v_min=0.0, gap_update="forward")


def model_trajectories(
    name: str,
    es: EventSet,
    env_cfg,
    reward_cfg=None,
    idm: IDMParams | None = None,
    safety=None,
    policy=None,
):
    """Trajectories of a model driven through the batched env: the ``human`` replay, ``idm``, or any
    other name with ``policy`` (a TensorDict module from raw observation to action, e.g. the policy
    of ``load_policy``, or a population's of ``load_policies`` with one ``reward_cfg`` per member; run
    deterministically). ``safety``: the safety layer for controlled models (the human replay is the
    record, never filtered)."""
    if policy is not None:
        return evaluate_policy(policy, es, env_cfg, reward_cfg, safety=safety)
    if name == "human":
        return env_trajectories(es, human_policy(es, env_cfg.dt), replay_env_cfg(env_cfg), reward_cfg)
    if name == "idm":
        return env_trajectories(es, idm_policy(idm or IDMParams()), env_cfg, reward_cfg, safety=safety)
    raise ValueError(f"unknown baseline '{name}' (human or idm; a trained model needs policy=)")


def observed_by(policy, env_cfg) -> EnvConfig:
    """``env_cfg`` with the observation ``policy`` was trained on (its ``obs_spec``, a
    ``physics.observation.ObsSpec`` carried by every checkpoint); unchanged for a module without one (IDM,
    a replay)."""
    e = EnvConfig.merged(env_cfg)
    spec = getattr(policy, "obs_spec", None)
    if spec is None:
        return e
    return dataclasses.replace(e, **spec.env_fields())


@torch.no_grad()
def evaluate_policy(policy, es: EventSet, env_cfg, reward_cfg=None, safety=None) -> dict:
    """A policy (raw observation -> action) run deterministically over every event of ``es``,
    behind the safety filter when ``safety`` is given, in an env that observes what it was trained on
    (a population's: every member over every event, ``env_trajectories``)."""
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return env_trajectories(es, policy, observed_by(policy, env_cfg), reward_cfg, safety=safety)
