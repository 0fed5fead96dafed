"""Every builder of a training run, flat, in the style of TorchRL's sota-implementations: the
training env, the actor and critic networks, the exploration module, the agent (networks + TorchRL
loss + target updater + optimiser) of each algorithm, the replay buffer, the collector, and the
exported policy (observation normalisation + actor). ``make_agent`` is the one place that
changes between DDPG, TD3 and SAC."""

from __future__ import annotations

import contextlib
import math
import warnings
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import (
    InteractionType,
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
)
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torch.optim.swa_utils import AveragedModel
from torchrl.collectors import Collector
from torchrl.data import Bounded
from torchrl.envs import (
    Compose,
    InitTracker,
    ObservationNorm,
    RewardSum,
    StepCounter,
    Transform,
    TransformedEnv,
)
from torchrl.modules import (
    OrnsteinUhlenbeckProcessModule,
    ProbabilisticActor,
    TanhModule,
    TanhNormal,
    ValueOperator,
)
from torchrl.objectives import DDPGLoss, SACLoss, TD3Loss, ValueEstimators

from ..data import EventSet
from ..env import CarFollowingEnv
from ..env.safety import with_safety_filter
from ..params import ALGOS, LR_SCHEDULES, NOISES, POPULATION_ALGOS, EnvConfig
from ..physics.observation import ObsSpec, trajectory_observation
from .population import (
    MemberGaussian,
    MemberOU,
    MemberReplay,
    MembersPolicy,
    MemberStreams,
    MemberWarmup,
    StackedMLP,
    member_axis,
)

REPLAY_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)
OBS_KEY = "observation"
CRITIC_KEY = "critic_extra"  # what only the critic reads (``agent.critic_obs``; CarFollowingEnv's critic_obs)
CRITIC_LOSSES = {"ddpg": ("loss_value",), "td3": ("loss_qvalue",), "sac": ("loss_qvalue", "loss_alpha")}


# ---------------------------------------------------------------- env and observation normalisation
def record_observation(es: EventSet, env_cfg=None, spec: ObsSpec | None = None) -> torch.Tensor:
    """The observation of ``spec`` (default: ``env.obs``) at every recorded step of ``es`` [N, T, width]:
    the human drivers' own states, accelerations and leaders (the env's convention: the first step's
    previous acceleration is the record's first)."""
    e = EnvConfig.merged(env_cfg)
    td = es.td
    acc = es.human_accel(e.dt)
    spec = ObsSpec.of(e) if spec is None else spec
    return trajectory_observation(spec, td["v"], td["gap"], td["rel"], acc, acc[:, 0], td["v_lead"], e.dt, es.length)


def obs_stats(es: EventSet, env_cfg=None, spec: ObsSpec | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std of each observation column (of ``spec``; default ``env.obs``, by default v, gap, rel)
    over every recorded step of ``es`` (the training events)."""
    x = record_observation(es, env_cfg, spec)[es.valid_mask()].float()
    return x.mean(0), x.std(0).clamp_min(1e-3)


def replay_keys(critic_extra: bool) -> tuple:
    """What the replay buffer keeps of a transition: ``REPLAY_KEYS``, and the critic's own features."""
    return REPLAY_KEYS + ((CRITIC_KEY, ("next", CRITIC_KEY)) if critic_extra else ())


def obs_norm(loc: torch.Tensor, scale: torch.Tensor, key: str = OBS_KEY) -> ObservationNorm:
    return ObservationNorm(loc=loc.clone(), scale=scale.clone(), in_keys=[key], standard_normal=True)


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
    critic_norm: tuple | None = None,
) -> TransformedEnv:
    """The training env: ``weights`` [N] the chance of each event at a reset (a mixture; None: uniform);
    ``rewards``: a population's, one reward config per member, each member one env replica of
    ``env.num_envs`` slots (None: one replica under ``cfg.reward``);
    ``behind``: (k, IDMParams, b_max) of human drivers behind every car (``CarFollowingEnv``);
    ``critic_norm``: (loc, scale) of ``agent.critic_obs``'s features (``critic_extra``), normalised as the
    observation is when ``agent.obs_norm``."""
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
        critic_obs=cfg.agent.critic_obs,
    )
    norm = (loc, scale) if cfg.agent.obs_norm else (None, None)
    transforms = [InitTracker(), StepCounter(), RewardSum(), *obs_transforms(float(cfg.agent.obs_gap_max), *norm)]
    if base.critic_spec is not None and cfg.agent.obs_norm:
        if critic_norm is None:
            raise ValueError("agent.critic_obs with agent.obs_norm: the critic's features need their (loc, scale)")
        transforms.append(obs_norm(*critic_norm, key=CRITIC_KEY))
    return TransformedEnv(base, Compose(*transforms))


def action_spec_of(env_cfg) -> Bounded:
    """The (unbatched) action spec: one acceleration in [a_min, a_max] m/s^2."""
    return Bounded(low=float(env_cfg.a_min), high=float(env_cfg.a_max), shape=(1,))


# ---------------------------------------------------------------- networks
def make_actor(agent_cfg, obs_dim: int, action_spec, members: int = 1) -> TensorDictSequential:
    """The deterministic actor of ``members`` stacked members (``population.StackedMLP``; input [P, ...]):
    observation -> tanh-bounded acceleration (DDPG and TD3; SAC's actor is ``make_sac_actor``, whose
    deterministic mode has the same interface)."""
    if agent_cfg.algo == "sac":
        return make_sac_actor(agent_cfg, obs_dim, action_spec, members)
    net = StackedMLP(members, obs_dim, action_spec.shape[-1], list(agent_cfg.actor_hidden))
    return TensorDictSequential(
        TensorDictModule(net, in_keys=[OBS_KEY], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec),
    )


def make_sac_actor(agent_cfg, obs_dim: int, action_spec, members: int = 1) -> ProbabilisticActor:
    """SAC's tanh-normal actor; its deterministic mode (evaluation) is tanh of the mean."""
    net = nn.Sequential(
        StackedMLP(members, obs_dim, 2 * action_spec.shape[-1], list(agent_cfg.actor_hidden)),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4),
    )
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[OBS_KEY], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        default_interaction_type=InteractionType.RANDOM,
        return_log_prob=False,
    )


def make_critic(agent_cfg, obs_dim: int, action_dim: int, members: int = 1, extra_dim: int = 0) -> ValueOperator:
    """Q(observation, [critic_extra,] action): ``extra_dim`` the width of the critic's own features
    (``agent.critic_obs``; 0: none), read from ``critic_extra``."""
    net = StackedMLP(members, obs_dim + extra_dim + action_dim, 1, list(agent_cfg.critic_hidden))
    return ValueOperator(net, in_keys=[OBS_KEY, *([CRITIC_KEY] if extra_dim else []), "action"])


def critic_extra_dim(env) -> int:
    """Width of the env's ``critic_extra`` (0 without ``agent.critic_obs``)."""
    spec = env.observation_spec
    return spec[CRITIC_KEY].shape[-1] if CRITIC_KEY in spec.keys() else 0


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
    own stream (``streams``; default: a population of one). SAC explores with its own stochastic actor:
    None."""
    a = agent_cfg
    streams = streams or MemberStreams()
    if a.algo == "sac":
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
    if a.noise == "gaussian":
        return MemberGaussian(
            spec=action_spec,
            sigma_init=a.sigma_init,
            sigma_end=a.sigma_end,
            annealing_num_steps=max(1, anneal_frames),
            safe=True,
            streams=streams,
        )
    raise ValueError(f"agent.noise must be one of {NOISES}, got {a.noise!r}")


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
    ``explore`` the exploration noise module (None for SAC), ``collect_policy`` what the collector
    runs (actor + noise, or SAC's sampling actor), ``loss`` TorchRL's loss module (``loss_fn`` the
    callable that computes it: compiled or not), ``optimizer`` one Adam over every group
    (actor / critic / alpha) with one learning rate each, ``actor_delay`` the updates between
    actor (and target) steps (TD3's delayed policy updates)."""

    algo: str
    actor: TensorDictModuleBase
    critic: TensorDictModuleBase
    explore: TensorDictModuleBase | None
    collect_policy: TensorDictModuleBase
    loss: torch.nn.Module
    loss_fn: object
    target_updater: "PolyakUpdate"
    optimizer: torch.optim.Optimizer
    base_lrs: list
    groups: list  # param group names, in optimizer order
    actor_delay: int = 1
    export: str = "online"  # the actor validated, selected and saved: online | target | swa
    swa: object = None  # torch.optim.swa_utils.AveragedModel of the actor (export=swa)
    members: int = 1  # the population's size P: every network stacked P times (population.py)
    streams: MemberStreams | None = None  # each member's random stream
    clip_groups: list = None  # per network: [(parameter, member axis)] (per-member gradient clipping)
    member_axes: list = None  # the member axis of each optimiser parameter, in the optimiser's order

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

    def critic_keys(self) -> tuple[str, ...]:
        """The losses stepped on every update (the actor's joins every ``actor_delay``)."""
        return CRITIC_LOSSES[self.algo]


def _params(td_params) -> list:
    return [t for t in td_params.flatten_keys().values() if t.requires_grad]  # parameters, not buffers


def make_loss(agent_cfg, actor, critic, action_spec):
    """TorchRL's loss of ``agent.algo`` with ``reduction="none"`` (each member's mean is taken by the
    trainer, ``population.member_losses``)."""
    a = agent_cfg
    if a.algo == "ddpg":
        loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True, reduction="none")
        groups = {"actor": loss.actor_network_params, "critic": loss.value_network_params}
    elif a.algo == "td3":
        loss = TD3Loss(
            actor,
            critic,
            action_spec=action_spec,
            num_qvalue_nets=2,
            policy_noise=a.policy_noise,
            noise_clip=a.noise_clip,
            loss_function="l2",
            delay_actor=True,
            delay_qvalue=True,
            reduction="none",
        )
        groups = {"actor": loss.actor_network_params, "critic": loss.qvalue_network_params}
    elif a.algo == "sac":
        loss = SACLoss(
            actor,
            critic,
            num_qvalue_nets=2,
            loss_function="l2",
            alpha_init=a.alpha_init,
            target_entropy="auto" if a.target_entropy is None else a.target_entropy,
            action_spec=action_spec,
            delay_qvalue=True,
            reduction="none",
            scalar_output_mode="exclude",
        )
        groups = {"actor": loss.actor_network_params, "critic": loss.qvalue_network_params}
    else:
        raise ValueError(f"agent.algo must be one of {ALGOS}, got {a.algo!r}")
    loss.make_value_estimator(ValueEstimators.TD0, gamma=a.gamma)
    return loss, groups


def make_agent(cfg, env, action_spec, frame_budget: int, seeds: list, device="cpu") -> Agent:
    """Networks, exploration, TorchRL loss, target updater and optimiser of ``cfg.agent.algo`` for a
    population of ``len(seeds)`` members (a run alone: one); ``make_collect_policy`` puts the collection
    policy behind the safety filter.

    Member p's networks are initialised under ``torch.manual_seed(seeds[p])``, actor then critic; its
    own random stream (exploration, warm-up actions, replay draws) then continues from there. The global
    generator, which TorchRL's losses draw from themselves (TD3's target smoothing noise, SAC's actions), is
    then seeded ``seeds[0] + 2**32``: a seed no member has, so it never replays a member's stream."""
    a = cfg.agent
    P = len(seeds)
    if a.algo not in POPULATION_ALGOS and P > 1:
        raise ValueError(
            "agent.algo=sac: SAC's temperature (log_alpha) is one parameter of TorchRL's SACLoss, "
            "shared by every member: a population of SAC runs would couple them (train SAC runs alone)"
        )
    if a.algo == "td3" and critic_extra_dim(env):
        raise ValueError(
            "agent.critic_obs: not with agent=td3 (TorchRL's TD3Loss hands its critics only the actor's inputs "
            "in the actor loss): use agent=ddpg or agent=sac"
        )
    obs_dim = env.observation_spec[OBS_KEY].shape[-1]
    actor = make_actor(a, obs_dim, action_spec, P).to(device)
    critic = make_critic(a, obs_dim, action_spec.shape[-1], P, critic_extra_dim(env)).to(device)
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
    loss, groups = make_loss(a, actor, critic, action_spec)
    loss.to(device)
    lrs = {"actor": a.lr_actor, "critic": a.lr_critic}
    twin = "qvalue_network_params" if a.algo in ("td3", "sac") else None  # TorchRL stacks the twins in front
    named = {
        k: [
            (t, member_axis(twin if k == "critic" and twin else str(key)))
            for key, t in p.flatten_keys(".").items()
            if t.requires_grad
        ]
        for k, p in groups.items()
    }
    param_groups = [{"params": [t for t, _ in named[k]], "lr": lrs[k]} for k in groups]
    names = list(groups)
    if a.algo == "sac":
        param_groups.append({"params": [loss.log_alpha], "lr": a.lr_alpha})
        names.append("alpha")
    optimizer = torch.optim.Adam(param_groups, **_adam_kwargs())
    axes = [ax for k in groups for _, ax in named[k]] + ([None] if a.algo == "sac" else [])
    return Agent(
        algo=a.algo,
        actor=actor,
        critic=critic,
        explore=explore,
        collect_policy=policy,
        loss=loss,
        loss_fn=compile_loss(loss) if a.compile else loss,
        target_updater=PolyakUpdate(loss, a.tau),
        optimizer=optimizer,
        base_lrs=[g["lr"] for g in param_groups],
        groups=names,
        actor_delay=int(a.policy_delay) if a.algo == "td3" else 1,
        export=a.export_actor,
        swa=AveragedModel(actor) if a.export_actor == "swa" else None,
        members=P,
        streams=streams,
        clip_groups=[named[k] for k in groups],
        member_axes=axes,
    )


def _adam_kwargs() -> dict:
    """Fused Adam (one kernel over every tensor) where this torch build has it for CPU tensors."""
    try:
        torch.optim.Adam([torch.zeros(1, requires_grad=True)], fused=True)
        return {"fused": True}
    except (RuntimeError, ValueError, TypeError):
        return {"foreach": True}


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
                    src.append(source[key].data)
                    tgt.append(t.data)
        if not tgt:
            raise ValueError("the loss has no target parameters to average")
        self.sources, self.targets = src, tgt

    @torch.no_grad()
    def step(self) -> None:
        torch._foreach_lerp_(self.targets, self.sources, self.tau)


def compile_loss(loss):
    """``torch.compile`` of the loss module's forward (TorchRL's tensordict calls become one graph):
    falls back to the eager module, with a warning, where compilation fails (no C++ compiler)."""
    _ = loss.in_keys  # resolve the lazily built keys first: else the second call recompiles
    compiled = torch.compile(loss, dynamic=False)
    state = {"fn": None}

    def run(td):
        if state["fn"] is None:
            try:
                with warnings.catch_warnings():  # tensordict's own deprecation note on a torch.compile config flag
                    warnings.filterwarnings("ignore", message=".*inline_inbuilt_nn_modules", category=FutureWarning)
                    out = compiled(td)
                state["fn"] = compiled
                return out
            except Exception as e:  # noqa: BLE001 - any compiler failure: run eager
                warnings.warn(
                    f"torch.compile of the loss failed ({type(e).__name__}); running it eagerly",
                    RuntimeWarning,
                    stacklevel=2,
                )
                state["fn"] = loss
        return state["fn"](td)

    return run


def lr_factor(schedule: str, frac: float, end: float) -> float:
    """Learning-rate multiplier at fraction ``frac`` of the frame budget: constant, or annealed
    (linearly or by a half cosine) from 1 to ``end``."""
    frac = min(max(frac, 0.0), 1.0)
    if schedule == "constant":
        return 1.0
    if schedule == "linear":
        return 1.0 + (end - 1.0) * frac
    if schedule == "cosine":
        return end + (1.0 - end) * 0.5 * (1.0 + math.cos(math.pi * frac))
    raise ValueError(f"agent.lr_schedule must be one of {LR_SCHEDULES}, got {schedule!r}")


# ---------------------------------------------------------------- data flow
def make_buffer(agent_cfg, streams: MemberStreams | None = None, device="cpu") -> MemberReplay:
    """Uniform replay (with replacement) of each member's own transitions (stored on ``device``); the batch
    size is given to each ``sample`` call."""
    return MemberReplay(agent_cfg.buffer_size, streams or MemberStreams(), device=device)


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
