"""Every builder of a training run, flat, in the style of TorchRL's sota-implementations: the
training env, the actor and critic networks, the exploration module, the agent (networks + TorchRL
loss + target updater + optimiser) of each algorithm, the replay buffer, the collector, and the
exported policy (observation normalisation + actor). What changes between algorithms is theirs
(``algorithms/``: the registry); ``make_agent`` asks it."""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torch.optim.swa_utils import AveragedModel
from torchrl.collectors import Collector
from torchrl.data import Bounded
from torchrl.data.postprocs import MultiStep
from torchrl.envs import (
    Compose,
    InitTracker,
    ObservationNorm,
    RewardSum,
    StepCounter,
    Transform,
    TransformedEnv,
)
from torchrl.modules import OrnsteinUhlenbeckProcessModule, ValueOperator

from ..data import EventSet
from ..data.mixture import build_mixture
from ..env import CarFollowingEnv
from ..env.safety import filter_params, penalised_reward, with_safety_filter
from ..params import EcoError, EnvConfig
from ..physics.observation import ObsSpec, trajectory_observation
from ..physics.platoon import humans_behind
from .algorithms import algorithm
from .algorithms.base import OBS_KEY, Algorithm
from .population import (
    MemberGaussian,
    MemberOU,
    MemberReplay,
    MembersPolicy,
    MemberStreams,
    MemberWarmup,
    StackedMLP,
)
from .update import Update, adam

REPLAY_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)


class DeviceError(EcoError, ValueError):
    """A device that is not there (device=cuda without a GPU)."""


def resolve_device(name: str) -> str:
    """``device=cpu|cuda|auto`` as a torch device name: auto is cuda where torch sees a GPU, else cpu."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise DeviceError(
            "device: cuda asked for, but torch sees no GPU here (its build: "
            f"{torch.__version__}); use device=cpu or device=auto"
        )
    return name


# ---------------------------------------------------------------- env and observation normalisation
def record_observation(es: EventSet, env_cfg=None) -> torch.Tensor:
    """The observation of ``env.obs`` at every recorded step of ``es`` [N, T, width]:
    the human drivers' own states, accelerations and leaders (the env's convention: the first step's
    previous acceleration is the record's first)."""
    e = EnvConfig.merged(env_cfg)
    td = es.td
    acc = es.human_accel(e.dt)
    return trajectory_observation(
        ObsSpec.of(e), td["v"], td["gap"], td["rel"], acc, acc[:, 0], td["v_lead"], e.dt, es.length
    )


def obs_stats(es: EventSet, env_cfg=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std of each observation column (of ``env.obs``, by default v, gap, rel) over every recorded
    step of ``es`` (the training events)."""
    x = record_observation(es, env_cfg)[es.valid_mask()].float()
    return x.mean(0), x.std(0).clamp_min(1e-3)


def obs_norm(loc: torch.Tensor, scale: torch.Tensor) -> ObservationNorm:
    return ObservationNorm(loc=loc.clone(), scale=scale.clone(), in_keys=[OBS_KEY], standard_normal=True)


def observe(obs: torch.Tensor, gap_max: float) -> torch.Tensor:
    """What the actor and critic see of a raw observation [..., 3] = (v, gap, rel): the gap capped at
    ``gap_max`` (``agent.obs_gap_max``: a range-limited gap sensor; inf: unchanged). The one home of
    this rule: ``GapRange`` applies it in the training env and in every exported policy."""
    if gap_max == math.inf:
        return obs
    return torch.cat([obs[..., :1], obs[..., 1:2].clamp_max(gap_max), obs[..., 2:]], -1)


class GapRange(Transform):
    """``observe`` as a TorchRL transform on ``observation`` (before the normalisation): in the training
    env, and first in the exported policy (``make_policy``), so that a checkpoint carries its own range.
    The env's ``state`` (what the safety filter reads), the reward and every metric keep the true gap."""

    def __init__(self, gap_max: float, in_keys=(OBS_KEY,)):
        super().__init__(in_keys=list(in_keys), out_keys=list(in_keys))
        self.gap_max = float(gap_max)

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        return observe(obs, self.gap_max)

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)


def obs_transforms(gap_max: float = math.inf, loc=None, scale=None) -> list[Transform]:
    """The observation pipeline of the learned policy, in the training env and in the exported policy:
    the gap range (when finite), then the normalisation (when ``loc`` is given)."""
    return ([GapRange(gap_max)] if gap_max < math.inf else []) + ([obs_norm(loc, scale)] if loc is not None else [])


def make_train_env(
    es: EventSet,
    cfg,
    loc,
    scale,
    seed: int,
    safety_filter: bool,
    weights=None,
    rewards: list | None = None,
    device="cpu",
    behind: tuple | None = None,
) -> TransformedEnv:
    """The training env: ``weights`` [N] the chance of each event at a reset (a mixture; None: uniform);
    ``rewards``: a population's, one reward config per member, each member one env replica of
    ``env.num_envs`` slots (None: one replica under ``cfg.reward``);
    ``behind``: (k, IDMParams, b_max) of human drivers behind every car (``CarFollowingEnv``)."""
    base = CarFollowingEnv(
        es,
        cfg.reward if rewards is None else list(rewards),
        cfg.env,
        batch_size=cfg.env.num_envs,
        mode="train",
        seed=seed,
        safety_filter=safety_filter,
        weights=weights,
        replicas=1 if rewards is None else len(rewards),
        device=device,
        behind=behind,
    )
    norm = (loc, scale) if cfg.agent.obs_norm else (None, None)
    transforms = [InitTracker(), StepCounter(), RewardSum(), *obs_transforms(float(cfg.agent.obs_gap_max), *norm)]
    return TransformedEnv(base, Compose(*transforms))


def action_spec_of(env_cfg) -> Bounded:
    """The (unbatched) action spec: one acceleration in [a_min, a_max] m/s^2 (its bounds whole tensors, not
    expanded scalars, which TorchRL's losses make contiguous on their first call: a compiled update would
    compile twice)."""
    return Bounded(low=torch.full((1,), float(env_cfg.a_min)), high=torch.full((1,), float(env_cfg.a_max)))


# ---------------------------------------------------------------- networks
def make_actor(agent_cfg, obs_dim: int, action_spec, members: int = 1):
    """The actor of ``agent.algo`` of ``members`` stacked members (input [P, ...]); its deterministic mode
    maps an observation to a tanh-bounded acceleration (evaluation, export)."""
    return algorithm(agent_cfg).make_actor(obs_dim, action_spec, members)


def make_critic(agent_cfg, obs_dim: int, action_dim: int, members: int = 1) -> ValueOperator:
    """Q(observation, action) of ``agent.algo``."""
    return algorithm(agent_cfg).make_critic(obs_dim, action_dim, members)


def stacked_nets(module) -> list:
    """The ``StackedMLP`` networks inside a module, in order."""
    return [m for m in module.modules() if isinstance(m, StackedMLP)]


# ---------------------------------------------------------------- exploration
def ou_process_params(std: float, corr_time: float, dt: float) -> dict:
    """TorchRL's OU module in the units of the config: a process with stationary standard
    deviation ``std`` (m/s^2) and correlation time ``corr_time`` (s), stepped every ``dt`` s.
    TorchRL steps x' = x + theta*(mu - x)*dt + sigma*sqrt(dt)*N(0, 1): with rho = exp(-dt/corr_time),
    theta = (1 - rho)/dt and sigma = std*sqrt(1 - rho^2)/sqrt(dt) give exactly that process."""
    rho = math.exp(-dt / corr_time)
    return {"theta": (1.0 - rho) / dt, "sigma": std * math.sqrt(1.0 - rho * rho) / math.sqrt(dt), "dt": dt}


def ou_spread(std: float, corr_time: float, dt: float, steps: int) -> float:
    """Standard deviation of that OU noise ``steps`` steps after an episode start (TorchRL starts it at 0)."""
    rho = math.exp(-dt / corr_time)
    return std * math.sqrt(1.0 - rho ** (2 * steps))


def make_exploration(agent_cfg, action_spec, anneal_frames: int, dt: float, streams: MemberStreams | None = None):
    """Exploration noise added to the actor's action, annealed from ``sigma_init`` to ``sigma_end``
    (both m/s^2: the noise's standard deviation) over ``anneal_frames`` frames, each member's from its
    own stream (``streams``; default: a population of one). An algorithm whose actor samples (the SAC
    family) explores by itself: None."""
    a = agent_cfg
    streams = streams or MemberStreams()
    if algorithm(a).stochastic:
        return None
    if a.noise == "ou":
        return MemberOU(
            spec=action_spec,
            **ou_process_params(a.sigma_init, a.ou_corr_time, dt),
            eps_init=1.0,
            eps_end=a.sigma_end / a.sigma_init,
            annealing_num_steps=max(1, anneal_frames),
            safe=True,
            streams=streams,
        )
    return MemberGaussian(  # agent.noise: ou | gaussian (checked with the config)
        spec=action_spec,
        sigma_init=a.sigma_init,
        sigma_end=a.sigma_end,
        annealing_num_steps=max(1, anneal_frames),
        safe=True,
        streams=streams,
    )


def anneal_exploration_(module, frames: int) -> None:
    """``module.step(frames)``, fast: TorchRL's OU module anneals its factor with ``frames``
    tensor steps in a Python loop (a large share of a training run's wall time, docs/training.md);
    this does the same float32 arithmetic (eps <- max(eps_end, eps - (eps_init -
    eps_end) / annealing_num_steps), ``frames`` times) on numpy scalars, bit for bit (a test)."""
    if not isinstance(module, OrnsteinUhlenbeckProcessModule):  # (MemberOU is one)
        if module is not None:
            module.step(frames)
        return
    eps, end = np.float32(module.eps.item()), np.float32(module.eps_end.item())
    d = np.float32(np.float32(module.eps_init.item()) - end) / np.float32(module.annealing_num_steps)
    for _ in range(int(frames)):
        if eps <= end:
            break
        eps = max(end, np.float32(eps - d))
    module.eps.data.fill_(float(eps))


def exploration_std(module, batch=None) -> float:
    """The noise really added: the standard deviation of the OU state times its annealing factor
    over the collected ``batch`` (the OU noise starts at 0 at each episode start, so this is below
    ``sigma`` early in episodes); the Gaussian's current sigma; nan without an exploration module."""
    if module is None:
        return float("nan")
    if isinstance(module, OrnsteinUhlenbeckProcessModule):
        if batch is not None and "_ou_prev_noise" in batch.keys():
            return float(module.eps) * float(batch.get("_ou_prev_noise").float().std())
        return float("nan")
    return float(module.sigma)


# ---------------------------------------------------------------- the agent
@dataclass
class Agent:
    """What an algorithm is made of. ``actor`` is the deterministic policy (evaluation, export),
    ``explore`` the exploration noise module (None for the SAC family), ``collect_policy`` what the
    collector runs (actor + noise, or the sampling actor), ``loss`` TorchRL's loss module, ``update`` the
    compiled step of all of it (``update.Update``), ``optimizer`` one Adam over every group (actor /
    critic / alpha) with one tensor learning rate each, ``algorithm`` the registry's entry."""

    algorithm: Algorithm
    actor: TensorDictModuleBase
    critic: TensorDictModuleBase
    explore: TensorDictModuleBase | None
    collect_policy: TensorDictModuleBase
    loss: torch.nn.Module
    target_updater: "PolyakUpdate | None"
    optimizer: torch.optim.Optimizer
    groups: list  # param group names, in optimizer order
    export: str = "online"  # the actor validated, selected and saved: online | target | swa
    swa: object = None  # torch.optim.swa_utils.AveragedModel of the actor (export=swa)
    members: int = 1  # the population's size P: every network stacked P times (population.py)
    streams: MemberStreams | None = None  # each member's random stream
    clip_groups: list = None  # per network: [(parameter, member axis)] (per-member gradient clipping)
    member_axes: list = None  # the member axis of each optimiser parameter, in the optimiser's order
    update: Update = None

    @property
    def algo(self) -> str:
        return self.algorithm.name

    @property
    def actor_delay(self) -> int:
        """Updates between two actor (and target) steps (TD3's, CrossQ's delayed policy updates)."""
        return self.algorithm.actor_delay()

    def has_target_actor(self) -> bool:
        return "target_actor_network_params" in self.loss._modules

    def exported(self):
        """A context in which ``actor`` holds the exported weights: its own (online), the
        Polyak-averaged target copy (target: DDPG, TD3), or the equal-weight average of the actor
        since ``swa_start`` (swa; the online weights until the first average)."""
        if self.export == "target" and self.has_target_actor():
            return self.loss.target_actor_network_params.to_module(self.actor)
        if self.export == "swa" and self.swa is not None and int(self.swa.n_averaged) > 0:
            return TensorDict.from_module(self.swa.module).to_module(self.actor)
        return contextlib.nullcontext()

    def export_state(self) -> dict:
        """The weights of the exported actor, as ``actor.state_dict()``."""
        with self.exported():
            return {k: v.detach().clone() for k, v in self.actor.state_dict().items()}

    def critic_state(self) -> dict:
        """The first critic's state (``make_critic``'s keys)."""
        return self.algorithm.critic_state(self.loss)


def make_agent(cfg, env, action_spec, frame_budget: int, seeds: list, device="cpu") -> Agent:
    """Networks, exploration, TorchRL loss, target updater, optimiser and the compiled update of
    ``cfg.agent.algo`` (the registry's) for a population of ``len(seeds)`` members (a run alone: one);
    ``make_collect_policy`` puts the collection policy behind the safety filter.

    Member p's networks are initialised under ``torch.manual_seed(seeds[p])``, actor then critic; its
    own random stream (exploration, warm-up actions, replay draws) then continues from there. The global
    generator, which TorchRL's losses draw from themselves (TD3's target smoothing noise, SAC's actions), is
    then seeded ``seeds[0] + 2**32``: a seed no member has, so it never replays a member's stream."""
    a = cfg.agent
    algo = algorithm(a)
    P = len(seeds)
    algo.check(P)
    obs_dim = env.observation_spec[OBS_KEY].shape[-1]
    actor = algo.make_actor(obs_dim, action_spec, P).to(device)
    critic = algo.make_critic(obs_dim, action_spec.shape[-1], P).to(device)
    nets = stacked_nets(actor) + stacked_nets(critic)
    states = []
    with torch.random.fork_rng(devices=[]):
        for p, seed in enumerate(seeds):
            torch.manual_seed(int(seed))
            for n in nets:
                n.init_member_(p)
            states.append(torch.get_rng_state())
    torch.manual_seed(int(seeds[0]) + 2**32)
    streams = MemberStreams(states)
    explore = make_exploration(a, action_spec, int(a.anneal_frac * frame_budget), float(cfg.env.dt), streams)
    policy = MembersPolicy(actor, P) if explore is None else TensorDictSequential(MembersPolicy(actor, P), explore)
    loss = algo.loss(actor, critic, action_spec)
    loss.to(device)
    groups = algo.param_groups(loss)
    compiled = a.compile and algo.compiles
    optimizer = adam([{"params": [t for t, _ in ps], "lr": lr} for _, ps, lr in groups], compiled=compiled)
    agent = Agent(
        algorithm=algo,
        actor=actor,
        critic=critic,
        explore=explore,
        collect_policy=policy,
        loss=loss,
        target_updater=PolyakUpdate(loss, a.tau) if algo.targets else None,
        optimizer=optimizer,
        groups=[name for name, _, _ in groups],
        export=a.export_actor,
        swa=AveragedModel(actor) if a.export_actor == "swa" else None,
        members=P,
        streams=streams,
        clip_groups=[ps for name, ps, _ in groups if name not in algo.unclipped],
        member_axes=[ax for _, ps, _ in groups for _, ax in ps],
    )
    agent.update = Update(agent, a.grad_clip, compiled, a.cudagraph)
    return agent


class PolyakUpdate:
    """The target networks' Polyak averaging, target <- (1 - tau) target + tau source, as TorchRL's
    ``SoftUpdate`` (which it replaces: one ``torch._foreach_lerp_`` over every tensor instead of a
    tensordict walk: much cheaper per update, ``python -m eco_torchrl.bench train``). Pairs
    every parameter of ``target_<name>_params`` in the loss with ``<name>_params`` (TorchRL's rule)."""

    def __init__(self, loss, tau: float):
        self.loss, self.tau = loss, float(tau)
        for k in getattr(loss, "_has_update_associated", {}):  # as TorchRL's updaters register themselves
            loss._has_update_associated[k] = True
        self.refresh()

    def refresh(self) -> None:
        """Re-read the tensors (after loading a state dict that may have replaced them)."""
        src, tgt = [], []
        for name in [n for n in self.loss._modules if n.startswith("target_") and n.endswith("_params")]:
            source = dict(getattr(self.loss, name[len("target_") :]).flatten_keys().items())
            for key, t in getattr(self.loss, name).flatten_keys().items():
                if source[key].requires_grad:  # parameters only (buffers such as the action bounds stay)
                    src.append(source[key])  # (the tensors themselves, not ``.data``: an alias of a parameter
                    tgt.append(t)  # is another input to the compiled update, which then rebuilds both per call)
        if not tgt:
            raise ValueError("the loss has no target parameters to average")
        self.sources, self.targets = src, tgt

    @torch.no_grad()
    def step(self) -> None:
        torch._foreach_lerp_(self.targets, self.sources, self.tau)


def lr_factor(schedule: str, frac: float, end: float) -> float:
    """Learning-rate multiplier at fraction ``frac`` of the frame budget: constant, or annealed
    (linearly or by a half cosine) from 1 to ``end``."""
    frac = min(max(frac, 0.0), 1.0)
    if schedule == "constant":
        return 1.0
    if schedule == "linear":
        return 1.0 + (end - 1.0) * frac
    return end + (1.0 - end) * 0.5 * (
        1.0 + math.cos(math.pi * frac)
    )  # cosine (agent.lr_schedule: checked with the config)


# ---------------------------------------------------------------- data flow
def make_buffer(agent_cfg, streams: MemberStreams | None = None, device="cpu") -> MemberReplay:
    """Replay (with replacement) of each member's own transitions (stored on ``device``), uniform or
    prioritized (``agent.replay``); the batch size is given to each ``sample`` call."""
    alpha = float(agent_cfg.per_alpha) if agent_cfg.replay == "prioritized" else None
    return MemberReplay(agent_cfg.buffer_size, streams or MemberStreams(), device=device, alpha=alpha)


def make_collector(env, policy, agent_cfg) -> Collector:
    return Collector(env, policy, frames_per_batch=agent_cfg.frames_per_batch * env.replicas, total_frames=-1)


def make_collect_policy(agent: Agent, action_spec, safety, env_cfg):
    """The collector's policy: uniform random warm-up actions (each member's from its own stream; the
    collector's ``init_random_frames`` would draw them for the whole batch, and bypass the filter), then
    the agent's own, behind the safety filter when ``safety`` is given; returns (policy, warm-up switch)."""
    warm = MemberWarmup(agent.collect_policy, action_spec, agent.streams)
    return (warm if safety is None else with_safety_filter(warm, safety, env_cfg)), warm


def make_policy(
    actor, loc=None, scale=None, gap_max: float = math.inf, obs: ObsSpec = ObsSpec(), members: int = 1
) -> TensorDictModuleBase:
    """The exported policy: raw observation -> action (the training env's observation pipeline, the gap
    range and the normalisation, then the actor, of ``members`` stacked members: on a flat batch of
    member-major slots, as a population's env has them). ``obs``: the ``ObsSpec`` of what the raw
    observation holds (``ObsSpec.of(env_cfg)``): kept as ``policy.obs_spec``, so that every evaluation builds its env with it
    (``env.rollout.observed_by``); ``policy.replicas`` is the population's size (the env replicas it drives)."""
    policy = TensorDictSequential(*obs_transforms(gap_max, loc, scale), MembersPolicy(actor, members))
    policy.replicas = int(members)
    policy.obs_spec = obs
    return policy


# ---------------------------------------------------------------- a run's parts
@dataclass
class Parts:
    """Everything a training run is made of, from its typed config (``make_run``)."""

    env: TransformedEnv  # the members' training env (one replica each)
    agent: Agent
    collect_policy: TensorDictModuleBase  # warm-up actions, then the agent's, behind the safety filter
    warmup: MemberWarmup  # the warm-up switch (``.active``)
    buffer: MemberReplay
    safety: object  # the safety filter's parameters (None: no filter)
    mixture: object  # the training mixture (``data.mixture``; None: the data's training events)
    loc: torch.Tensor  # the observation normalisation
    scale: torch.Tensor
    frame_budget: int  # cfg.episodes x the expected episode length
    device: torch.device


def frame_budget(episodes: int, train: EventSet, weights=None) -> int:
    """A run's frames: ``episodes`` x the expected episode length (steps) under the training distribution
    (uniform over ``train``, or the mixture's ``weights``)."""
    L = train.length
    mean_steps = float(L.float().mean()) - 1 if weights is None else float((weights * (L.double() - 1)).sum())
    return int(episodes * mean_steps)


def make_run(cfg, splits, seeds: list, rewards: list, drivers=None) -> Parts:
    """The parts of a run of ``cfg`` (the typed training config) for members with ``seeds`` and ``rewards``:
    the training events (or the mixture), the normalisation, the env, the agent, the collection policy and
    the replay buffer. ``drivers``: the IDMParams of the human drivers behind the car (``platoon.pattern``)."""
    a = cfg.agent
    safety = filter_params(cfg.safety)
    train, weights, mixture = splits.train, None, None
    if cfg.data.mixture:
        mixture = build_mixture(cfg.data.mixture, splits.train, float(cfg.env.dt), float(cfg.env.a_emergency))
        train, weights = mixture.events, mixture.weights
        print(f"[eco_torchrl] training mixture: {mixture.describe()}")
    # the normalisation: the data's training events' (default), or every event of the mixture
    loc, scale = obs_stats(train if a.obs_norm_on == "mixture" else splits.train, cfg.env)
    device = resolve_device(cfg.device)  # env, buffer, networks, losses (validation: on the cpu)
    k = humans_behind(cfg.platoon.pattern)
    if k and drivers is None:
        raise ValueError(f"platoon.pattern={cfg.platoon.pattern!r}: the drivers' IDMParams are needed (drivers=)")
    env = make_train_env(
        train,
        cfg,
        loc.to(device),
        scale.to(device),
        seed=seeds[0],
        device=device,
        safety_filter=safety is not None,
        weights=weights,
        rewards=rewards,
        behind=(k, drivers, cfg.platoon.b_max) if k else None,
    )
    env.base_env.set_replica_seeds(list(seeds))
    budget = frame_budget(cfg.episodes, train, weights)
    spec = action_spec_of(cfg.env)
    agent = make_agent(cfg, env, spec, budget, list(seeds), device=device)
    policy, warmup = make_collect_policy(agent, spec, safety, cfg.env)
    buffer = make_buffer(a, agent.streams, device=device)
    return Parts(env, agent, policy, warmup, buffer, safety, mixture, loc, scale, budget, device)


def replay_transitions(batch, members: int, safety, n_step: int = 1, gamma: float = 0.99) -> TensorDict:
    """What the replay buffer stores of a collected batch [envs, time], as [members, n] (member p's
    transitions in row p). Behind the safety filter: the applied action (or the actor's own,
    ``safety.buffer_action=policy``), and the intervention penalty ``safety.penalty``; then, for
    ``n_step`` > 1, the n-step transitions (``n_step_transitions``)."""
    if safety is None or "action_policy" not in batch.keys():
        out = batch.select(*REPLAY_KEYS)
    else:
        out = batch.select(*REPLAY_KEYS).clone(False)
        if safety.penalty > 0:
            reward = penalised_reward(
                out.get(("next", "reward")), batch.get("action_policy"), batch.get("action"), safety.penalty
            )
            out.set(("next", "reward"), reward)
        if safety.buffer_action == "policy":
            out.set("action", batch.get("action_policy"))
        elif safety.buffer_action != "applied":
            raise ValueError(f"safety.buffer_action must be 'applied' or 'policy', got {safety.buffer_action!r}")
    if n_step > 1:
        out = n_step_transitions(out, n_step, gamma)
    return out.reshape(members, -1)


def n_step_transitions(batch, n: int, gamma: float) -> TensorDict:
    """A collected batch [envs, time] as n-step transitions: TorchRL's ``MultiStep`` (each reward the
    discounted sum of up to ``n`` rewards of its episode within the batch, the next observation the one
    after them, ``steps_to_next_obs`` = k, which TorchRL's TD(0) estimator discounts by gamma^k). A window
    stops at its episode's end, so the next flags are those of the window's last step: ``MultiStep``
    keeps each step's own, which would bootstrap from a state the window reached by a collision."""
    out = MultiStep(gamma, n)(batch.clone(False))
    k = out.get("steps_to_next_obs").reshape(batch.shape)
    last = (torch.arange(batch.shape[-1]).expand_as(k) + k - 1).clamp(max=batch.shape[-1] - 1)
    for key in (("next", "done"), ("next", "terminated"), ("next", "truncated")):
        flag = batch.get(key)
        out.set(key, flag.gather(1, last.view(*last.shape, *([1] * (flag.dim() - 2))).expand_as(flag)))
    return out.select(*REPLAY_KEYS, "steps_to_next_obs")
