"""The typed settings of every part: the bottom of the package.

One dataclass per config group (``idm``, ``safety``, ``mpc``, ``oracle``, ``env``, ``data``, ``agent``,
``logger``, ``val_stress``, ``sumo``, ``falsify``, ``calibrate``), with its defaults (the one home of
each default: the YAML files of ``conf/`` select groups and set nothing a dataclass already says),
and the names a choice may take. The apps compose the Hydra config from these (``apps/config.py``),
convert it once and pass these objects down; the library never sees a DictConfig. This module
imports nothing from eco_torchrl and neither torch nor Hydra at import time. The reward's parameters
need the fuel-model registry and live with it in ``physics/reward.py``.
"""

from __future__ import annotations

import functools
import typing
from dataclasses import dataclass, field
from typing import Annotated, List, Optional

from annotated_types import Ge, Gt, Interval, Lt, MinLen


# The constraints of a field live on its type and pydantic checks them, the whole config at once
# (apps/config.py: ``load``): bounds as annotated-types (``Annotated[float, Gt(0)]``), a choice or any other
# test of one value as ``Check``/``OneOf``; a float field is finite unless it says ``MAY_BE_INF``. A rule
# across fields is the class's own ``rules(at)`` method, beside its fields.
class Check:
    """A constraint of one field that a bound cannot say: ``test(value)`` true, else ``why``."""

    def __init__(self, test, why: str):
        self.test, self.why = test, why

    def __repr__(self) -> str:
        return self.why.removeprefix("must be ")

    def __get_pydantic_core_schema__(self, source, handler):
        from pydantic_core import PydanticCustomError, core_schema  # lazy: only a config's validation needs it

        def check(v):
            if v is not None and not self.test(v):
                raise PydanticCustomError("check", "{why}, got {got}", {"why": self.why, "got": repr(v)})
            return v

        return core_schema.no_info_after_validator_function(check, handler(source))


class OneOf(Check):
    """The names a text field may take (``Annotated[str, OneOf(("ou", "gaussian"))]``, or ``choice("ou", "gaussian")``)."""

    def __init__(self, names):
        self.names = tuple(names)
        super().__init__(lambda v: v in self.names, f"must be one of {', '.join(self.names)}")


class _MayBeInf:
    """The marker of a float field that takes +-inf (nan never)."""

    def __repr__(self) -> str:
        return "may be inf"

    def __get_pydantic_core_schema__(self, source, handler):
        return {**handler(source), "allow_inf_nan": True}


MAY_BE_INF = _MayBeInf()
Seed = Annotated[int, Interval(ge=0, le=2**32 - 1)]  # what numpy and torch accept as a seed
Positive = Annotated[float, Gt(0)]
NonNegative = Annotated[float, Ge(0)]
Fraction = Annotated[float, Interval(ge=0, le=1)]  # a share, 0..1
Count = Annotated[int, Ge(1)]
Text = Annotated[str, Check(str.strip, "must be a non-empty string")]


def choice(*names: str) -> type:
    return Annotated[str, OneOf(names)]


def names_of(names) -> type:
    """A non-empty list of some of ``names``."""
    return Annotated[List[choice(*names)], MinLen(1)]


@functools.cache
def field_types(cls) -> dict:
    """Each field of dataclass ``cls`` and its plain type, the constraints stripped (``float``, ``int``,
    ``list``, ``Optional[float]``, ...)."""
    return typing.get_type_hints(cls)


SOURCES = ("synthetic", "ngsim", "files")  # data.source
EVAL_SPLITS = ("train", "val", "test", "all")  # which events an evaluation walks (all: no split made)
# the names every choice may take: the one list each, read by the config checks and by the code that branches
# the trainer's wall-time parts (timing.json; their sum is a run's training wall): first_update, a part of
# update, and final_evaluation (the test rows and the generalization report after training) are beside them
WALL_PARTS = ("startup", "collect", "extend_log", "update", "validate", "checkpoint")
SUMO_STEP_METHODS = ("euler", "ballistic")  # sumo.step_method (and both)
# env.obs: what the actor sees (physics/observation.py defines each); the base state always first
OBS_BASE = ("v", "gap", "rel")
OBS_FEATURES = OBS_BASE + ("accel", "lead_accel", "lead_speed_past", "lead_preview")


def override_key(o: str) -> str:
    """The config key a Hydra override sets: ``data.n_events`` of ``+data.n_events=80``, ``data`` of
    ``data=ngsim``, ``x`` of ``~x``."""
    return o.lstrip("+~").split("=", 1)[0].split("@", 1)[0]


class EcoError(Exception):
    """The base of every error the library raises on bad input (a config value, a data file, a
    checkpoint, a missing tool): ``str(e)`` says what and why, and the apps print it as
    ``error: <key>: <why>`` and exit with code 2 (``apps.common.reported``). The library never exits."""


class ConfigError(EcoError, ValueError):
    """A config value that cannot run; ``str(e)`` is ``<key>: <why>``."""

    def __init__(self, key: str, why: str):
        super().__init__(f"{key}: {why}")
        self.key, self.why = key, why


# ---------------------------------------------------------------- IDM (physics/idm.py)
PARAM_NAMES = ("v0", "T", "a", "b", "delta", "s0")  # the order of a parameter tensor's last dim


@dataclass
class IDMParams:
    """IDM parameters; also the typed schema of the ``idm`` config group."""

    v0: Positive = 35.8446  # desired speed, m/s
    T: Positive = 1.0542  # desired time headway, s
    a: Positive = 0.8632  # max acceleration, m/s^2
    b: Positive = 0.1965  # comfortable deceleration, m/s^2
    delta: Positive = 1.4654  # acceleration exponent
    s0: NonNegative = 1.4038  # jam distance, m

    def tensor(self, **kw):
        """The parameters as a [6] tensor in ``PARAM_NAMES`` order."""
        import torch  # lazy: params.py imports no torch (the Hydra schema loads without it)

        return torch.tensor([getattr(self, n) for n in PARAM_NAMES], **kw)

    @classmethod
    def from_tensor(cls, x) -> "IDMParams":
        vals = x.detach().tolist() if hasattr(x, "detach") else list(x)  # a tensor or a sequence
        return cls(**{n: float(v) for n, v in zip(PARAM_NAMES, vals, strict=True)})


# ---------------------------------------------------------------- the string behind (physics/platoon.py)
@dataclass
class PlatoonParams:
    """The cars behind the controlled car; also the typed schema of the ``platoon`` config group."""

    # the string behind the recorded leader, front to back: "av" (the evaluated model alone, the
    # default: every number as without a string) or e.g. "av human*5" (five human drivers behind it)
    pattern: Text = "av"
    # the human drivers' IDM: a conf/idm name or a .yaml path (default: the GA-calibrated IDM of Zhu et al.)
    driver: Text = "ngsim_ga"
    # the hardest a human car brakes (m/s^2, > 0): full braking on dry asphalt, mu*g with mu ~ 0.8, the
    # same physical limit as env.a_emergency (Treiber & Kesting 2013, ch. 15)
    b_max: Positive = 8.0


# ---------------------------------------------------------------- safety layer (physics/safety.py)
@dataclass
class SafetyParams:
    """The safety layer; also the typed schema of the ``safety`` config group."""

    enabled: bool = True  # the safety filter between the policy and the env (safety=none: off)
    # m/s^2: the leader's assumed hardest braking, a car's full braking on dry asphalt, mu*g with mu ~ 0.8
    # (Treiber & Kesting 2013, ch. 15); env.a_emergency's figure: the leader brakes as hard as the follower
    leader_decel: Positive = 8.0
    # s: the follower's response time tau, an automated controller's sensing-to-brake latency (RSS's rho;
    # 0.2-0.5 s usual): the filter's invariance holds for any tau >= 0, tau adds a margin of tau*v
    reaction_time: NonNegative = 0.3
    # m: the standstill gap s0, the IDM's published jam distance (Treiber et al. 2000; SUMO's minGap: 2.5 m)
    standstill_gap: NonNegative = 2.0
    # how the filter enters learning (docs/safety.md): the replay stores the action applied or the policy's...
    buffer_action: choice("applied", "policy") = "applied"
    # ...and each intervention costs ``penalty`` x (a_policy - a_applied) [m/s^2] of reward.
    penalty: NonNegative = 0.0


# ---------------------------------------------------------------- MPC (control/mpc.py)
@dataclass
class MPCParams:
    # "theirs": the MPC of Zhu et al. (2020), whose settings these defaults reproduce
    name: Text = "mpc"  # the row name in metrics.json / table.md
    horizon: Annotated[int, Ge(2)] = 10  # steps of env.dt (0.1 s): N = 10 (theirs)
    headway: Positive = 1.2  # s, desired time gap h: desired spacing = h v + standstill (theirs: hdw = 1.2, d0 = 0)
    standstill: NonNegative = 0.0  # m, d0
    gap_scale: Positive = 10.0  # m, normalises the spacing error (theirs: xr_max = 10)
    rel_scale: Positive = 8.0  # m/s, normalises the relative speed (theirs: vr_max = 8)
    jerk_scale: Positive = 60.0  # m/s^3, normalises the jerk (theirs: jerk_max = 60; a normaliser, not a bound)
    w_gap: NonNegative = 1.0  # weights (theirs: all 1)
    w_rel: NonNegative = 1.0  # weight of the relative speed
    w_jerk: NonNegative = 1.0  # weight of the jerk
    jerk_prev: bool = False  # also penalise u_0 - a_prev, the jump from the last applied acceleration (not theirs)
    v_max: Positive = 41.0  # m/s, speed bound over the horizon (theirs)
    gap_min: NonNegative = 0.0  # m, predicted spacing >= gap_min (theirs: xr >= 0), soft here (see slack_*)
    slack_l1: NonNegative = 10.0  # exact-penalty cost of the spacing slack: per m ...
    slack_l2: Positive = 1.0  # ... and per m^2
    w_fuel: NonNegative = 0.0  # > 0: the eco variant (conf/mpc/eco.yaml)
    # s of the leader's future the controller is told (env.preview_s's rule; past it the last previewed speed
    # is held); 0: the leader is assumed to keep its current speed
    preview_s: NonNegative = 0.0
    # m/s: the preview's forecast error (env.preview_noise's rule), drawn from a generator seeded preview_seed
    preview_noise: NonNegative = 0.0
    preview_seed: int = 0  # seed of the preview's forecast error
    fuel_v_max: Positive = 22.0  # m/s, top of the fuel surrogate's fit grid (the training events' top speed: 21.2)
    fuel_deg: Annotated[int, Interval(ge=0, le=5)] = 3  # polynomial degree in v of the surrogate's coefficients
    # OSQP tolerances. eps_rel = 0: a relative tolerance scales with |q| (the slack cost) and, over the
    # Hessian's smallest eigenvalue (0.007), left errors of 0.05 m/s^2 in u
    eps_abs: Positive = 1e-4
    eps_rel: NonNegative = 0.0  # OSQP relative tolerance
    max_iter: Count = 10000  # OSQP iterations per solve
    polish: bool = True  # OSQP polishing (an active-set refinement): the solution exact to ~1e-6 m/s^2


# ---------------------------------------------------------------- oracle (control/oracle/problem.py)
ORACLE_FILE = "oracle_trajectories.pt"  # an oracle run dir's plans (control/oracle/trajectories.py writes it)


# ---------------------------------------------------------------- the simulator (env/car_following.py)
@dataclass
class EnvConfig:
    """The ``env`` group, the simulator's settings; the env, the filter and the oracle read a (maybe
    partial) ``env`` node through ``merged``."""

    dt: Positive = 0.1  # s, NGSIM's sampling interval and the simulation step
    a_min: float = -2.0  # m/s^2, action bound (Zhu et al. 2020 code; its comments say +-3)
    a_max: float = 2.0  # m/s^2, the action's upper bound
    # m/s^2: full braking on dry asphalt, mu*g, mu ~ 0.8 (Treiber & Kesting 2013, ch. 15; SUMO's emergencyDecel:
    # 9); only the safety filter brakes below a_min, the policy acts within [a_min, a_max]
    a_emergency: float = -8.0
    v_min: NonNegative = 0.01  # m/s, speed floor (0 behind the safety filter: a follower behind it may stop)
    # trapezoid (paper): gap' = gap + dt*(rel+rel')/2; forward: gap' = gap + dt*rel' (the data files' convention)
    gap_update: choice("trapezoid", "forward") = "trapezoid"
    fuel_a_min: float = -1.5  # m/s^2, VT-Micro validity clip (its cubic terms explode outside)
    fuel_a_max: float = 3.0  # m/s^2, its top
    # train-mode resets: this share of the episodes starts far behind, gap + U(0, far_start_gap) m and speed
    # x U(0, 1), so that training sees a leader that pulled away (0: every episode starts at the record)
    far_start_prob: Fraction = 0.0
    far_start_gap: NonNegative = 150.0  # m
    # what the actor observes (physics/observation.py): v, gap, rel, then any of accel (the last applied), lead_accel,
    # lead_speed_past (over obs_past steps), lead_preview (the next preview_s s); checkpoints carry it
    obs: List[choice(*OBS_FEATURES)] = field(default_factory=lambda: list(OBS_BASE))
    obs_past: Annotated[int, Ge(0)] = 5  # steps of lead_speed_past
    # lead_preview, a V2V preview: the leader's speeds at preview_points look-aheads over the next preview_s
    # seconds, as offsets from its speed now (past an event's end the last recorded speed is held)
    preview_s: NonNegative = 5.0
    preview_points: Annotated[int, Ge(1)] = 5  # look-aheads of lead_preview
    # m/s: the preview as a forecast: each point off by Gaussian noise of std preview_noise x sqrt(look-ahead
    # in s), from each replica's own generator (0: the truth); an evaluation's own value says what its policy gets
    preview_noise: NonNegative = 0.0
    # s: the forecast error's correlation time, an AR(1) process per point (coefficient exp(-dt / this), from
    # its stationary law at an episode's start); 0: drawn afresh at every step
    preview_noise_corr_s: NonNegative = 0.0
    num_envs: Count = 128  # events stepped as one batch in training (chosen on validation: docs/training.md)
    eval_batch: Count = 1024  # batch of an evaluation (walks every event exactly once)
    # the step and its partial resets under torch.compile (env/car_following.py: _cycle; off: on this 2-core
    # CPU its compiles cost the default run more than they save, docs/benchmarks.md)
    compile: bool = False

    def rules(self, at: str) -> None:
        for key, ok, why in (
            ("a_min", self.a_min < self.a_max, f"must be < {at}a_max ({self.a_max})"),
            ("a_emergency", self.a_emergency <= self.a_min, f"must be <= {at}a_min ({self.a_min})"),
            ("fuel_a_min", self.fuel_a_min < self.fuel_a_max, f"must be < {at}fuel_a_max ({self.fuel_a_max})"),
        ):
            if not ok:
                raise ConfigError(at + key, f"{why}, got {getattr(self, key)}")
        if self.preview_noise_corr_s and not self.preview_noise:
            raise ConfigError(
                f"{at}preview_noise_corr_s",
                f"{self.preview_noise_corr_s} correlates the preview's forecast error: it needs {at}preview_noise > 0",
            )

    @classmethod
    def merged(cls, cfg=None) -> "EnvConfig":
        """These defaults overridden by the keys ``cfg`` sets (a mapping or DictConfig, maybe partial),
        each cast to its field's type; ValueError ``env.<key>: ...`` for a key that is not a field."""
        if cfg is None or isinstance(cfg, cls):
            return cfg if cfg is not None else cls()
        unknown = sorted(set(cfg.keys()) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(
                f"env.{unknown[0]}: not a setting of the env (choose {', '.join(cls.__dataclass_fields__)})"
            )
        cast = {float: float, int: int, str: str, bool: bool}  # and a list: of names
        return cls(
            **{k: cast.get(t, lambda x: [str(n) for n in x])(cfg[k]) for k, t in field_types(cls).items() if k in cfg}
        )


# ---------------------------------------------------------------- the data, the agent, the logger (config groups)
# the stress generators' families, by name (data/scenarios.py builds each one and checks this list)
STRESS_FAMILIES = (
    "stop_and_go",
    "hard_brake",
    "cut_in",
    "cut_out",
    "speed_range",
    "long",
    "noise",
    "initial_gap",
    "pull_away",
)
SUITE_FAMILIES = STRESS_FAMILIES[:-1]  # the stress suite's default: every family but pull_away (12,000 scenarios)
# Seeds of the stress generators, by use: a scenario generated for training never is one of validation or
# evaluation (the config checks hold every seed to its range; tests/test_mixture.py checks the scenarios).
SEED_RANGES = {"evaluation": (0, 1000), "validation": (1000, 2000), "training": (2000, 2**31)}


def seeds(use: str) -> type:
    """A stress generators' seed for ``use`` (``SEED_RANGES``; evaluation may take validation's: a
    validation-seed stress suite is how variants are compared)."""
    allowed = [SEED_RANGES[use]] + ([SEED_RANGES["validation"]] if use == "evaluation" else [])
    why = f"must be one of the {use} seeds, in {' or '.join(f'[{lo}, {hi})' for lo, hi in allowed)}"
    return Annotated[int, Check(lambda seed: any(lo <= seed < hi for lo, hi in allowed), why)]


@dataclass
class MixtureComponent:
    """One part of a training mixture (``data.mixture``): where its events come from, its share of the episodes."""

    # the configured data's training events, n events of the embedded HDM generator, or n scenarios per family
    kind: choice("data", "synthetic", "stress") = "data"
    weight: Positive = 1.0  # share of the resets drawn from this component (the weights are normalised)
    n: Count = 200  # synthetic: events; stress: scenarios per family
    seed: seeds("training") = 2000  # synthetic, stress
    families: names_of(STRESS_FAMILIES) = field(default_factory=lambda: list(SUITE_FAMILIES))  # stress only
    max_s: Annotated[float, Gt(1)] = 120.0  # stress: each scenario cut to this duration (s)


@dataclass
class DataConfig:
    source: choice(*SOURCES) = "synthetic"  # the embedded synthetic events, the NGSIM files, or data.files
    dir: Optional[Text] = None  # ngsim only; default ${oc.env:ECO_TORCHRL_DATA,...}
    files: List[Text] = field(default_factory=list)  # files only: .npz (values + offsets), .npy (pickled) or .mat paths
    split: choice("paper", "random") = "random"  # how train / val / test are made (evaluate's split=all: every event)
    # split=random: the share of events for training (with validation)
    train_ratio: Annotated[float, Interval(gt=0, lt=1)] = 0.7
    split_seed: Seed = 0  # split=random: the shuffle's seed
    val_fraction: Annotated[float, Interval(gt=0, lt=1)] = 0.1  # of the training events, for model selection
    min_length: Annotated[int, Ge(2)] = 20  # steps; shorter events are an error
    n_events: Count = 600  # synthetic only
    synthetic_seed: Seed = 0  # synthetic only
    # the training distribution: empty = the training events alone (uniform); else each reset draws a
    # component with its weight, then one of its events uniformly (data/mixture.py). Validation and test
    # stay the configured data's.
    mixture: List[MixtureComponent] = field(default_factory=list)

    def rules(self, at: str) -> None:
        if self.source != "ngsim" and self.split != "random":
            raise ConfigError(
                f"{at}split",
                f"{self.split} needs the real data (data=ngsim); data.source={self.source} only has split=random",
            )
        if self.source == "files" and not self.files:
            raise ConfigError(f"{at}files", "data.source=files needs data.files=[path, ...] (.npz, .npy or .mat)")


@dataclass
class AgentConfig:
    """The ``agent`` group: DDPG's defaults (the paper's algorithm; sizes chosen in docs/training.md);
    conf/agent/<algo>.yaml sets what another algorithm changes."""

    algo: Text = "ddpg"  # the paper's; the registry's modules: rl/algorithms/<algo>.py, conf/agent/<algo>.yaml
    actor_hidden: List[Count] = field(default_factory=lambda: [64, 64])  # the actor's hidden layer widths
    critic_hidden: List[Count] = field(default_factory=lambda: [64, 64])  # each critic's hidden layer widths
    lr_actor: Positive = 1e-4  # the actor's Adam learning rate
    lr_critic: Positive = 1e-3  # the critics' Adam learning rate
    lr_schedule: choice("constant", "linear", "cosine") = "constant"  # both learning rates, over the frame budget
    lr_end: Fraction = 0.0  # final learning rate / initial one (linear, cosine)
    gamma: Annotated[float, Interval(ge=0, lt=1)] = 0.99  # discount factor
    tau: Annotated[float, Interval(gt=0, le=1)] = 0.005  # Polyak rate of the target networks
    batch_size: Count = 256  # transitions per update (per member)
    buffer_size: Count = 200_000  # replay capacity in transitions (per member)
    frames_per_batch: Count = 1280  # = env.num_envs (128) x 10 steps
    updates_per_batch: Count = 32  # update-to-data ratio 32/1280 = 0.025 (docs/training.md)
    warmup_frames: Annotated[int, Ge(0)] = 5_120  # frames collected before the first update
    noise: choice("ou", "gaussian") = "ou"  # ddpg, td3; sac explores with its own stochastic actor
    sigma_init: Positive = 1.096  # m/s^2: standard deviation of the noise (ou: of its stationary law)
    sigma_end: NonNegative = 0.0913  # m/s^2, after anneal_frac of the frame budget
    # s: correlation time of the OU noise; it starts at 0 each episode, so within a 23 s event it reaches only
    # ~0.5-0.8 of sigma (train/noise_std logs the spread really added)
    ou_corr_time: Positive = 66.6
    anneal_frac: Fraction = 0.6  # of the frame budget
    obs_norm: bool = True  # normalise the observation by the training events' statistics
    # the events the normalisation statistics come from: data (the data's training events) | mixture (every
    # event of data.mixture: speeds and gaps the data never reaches get their own scale)
    obs_norm_on: choice("data", "mixture") = "data"
    # m: the gap the actor and critic observe is capped here (a range-limited gap sensor, builders.GapRange):
    # beyond it every gap looks the same, so the policy never extrapolates in gap (the training events never
    # exceed 88 m). The safety filter, the reward and every metric keep the true gap. .inf: no cap.
    obs_gap_max: Annotated[float, Gt(0), MAY_BE_INF] = 100.0
    grad_clip: NonNegative = 10.0  # max gradient norm per network and member (0: off)
    # n-step returns: each stored transition's reward is the discounted sum of the next n rewards of its episode
    # within the collected batch (TorchRL's MultiStep; builders.n_step_transitions), bootstrapped at gamma^k
    # (1: the paper's 1-step TD target)
    n_step: Count = 1
    critic_norm: bool = False  # LayerNorm after each hidden layer of the critics (as in SimBa, BRO)
    # the replay's draws: uniform (the paper's) | prioritized (proportional to |TD error|^per_alpha, with
    # importance weights^per_beta on the critics' losses, beta annealed to 1 over the budget; population.MemberReplay:
    # TorchRL's PrioritizedSampler needs its C++ extension, which does not load with this torch)
    replay: choice("uniform", "prioritized") = "uniform"
    per_alpha: Annotated[float, Interval(ge=0, le=1)] = 0.6  # prioritized: how much the priorities count (0: uniform)
    per_beta: Fraction = 0.4  # prioritized: the importance weights' exponent at the start (1 at the end)
    # learning from the oracle (rl/levers/demonstrations.py): an oracle run dir solved on this run's training events
    # (python -m eco_torchrl.oracle split=train with the run's data settings; any other events are refused)
    demo_oracle: Optional[Text] = None
    bc_pretrain_steps: Annotated[int, Ge(0)] = 0  # behaviour-cloning steps of the actor on its pairs before RL
    bc_lr: Positive = 1e-3  # the pretraining's Adam
    # TD3+BC-style term in the actor loss: bc_weight x mean (pi(s) - a_oracle)^2 on agent.batch_size pairs,
    # decaying linearly to 0 over bc_anneal_frac of the frame budget
    bc_weight: NonNegative = 0.0
    bc_anneal_frac: Fraction = 0.5  # of the frame budget
    # DDPGfD-style demonstrations in the replay: this share of every member's replay batch drawn from the oracle's
    # transitions (its commands with the env's reward for the member's weights), decaying linearly to 0 over
    # demo_anneal_frac of the frame budget
    demo_fraction: Annotated[float, Ge(0), Lt(1)] = 0.0
    demo_anneal_frac: Fraction = 0.5  # of the frame budget
    export_actor: choice("online", "target", "swa") = "swa"  # the actor validated, selected and saved as the policy
    swa_start: Fraction = 0.5  # swa: average the actor from this fraction of the frame budget on
    swa_every: Count = 8  # swa: updates between two additions to the average
    validate_both: bool = False  # also validate the online (or target) actor beside the exported one: a diagnostic
    compile: bool = True  # torch.compile the whole update (rl/update.py; falls back to eager, with a warning)
    cudagraph: bool = False  # on a GPU: the compiled update captured as a CUDA graph (tensordict's CudaGraphModule)
    policy_delay: Count = 2  # td3, crossq: critic updates per actor (and target) update
    num_critics: Count = 2  # td3 and the SAC family: critics (TorchRL's num_qvalue_nets; redq 10, tqc 5)
    critic_subsample: Count = 2  # redq: critics whose minimum is the target
    quantiles: Count = 25  # tqc: atoms per critic
    drop_quantiles: Annotated[int, Ge(0)] = 2  # tqc: top atoms dropped per critic from the pooled target
    renorm_momentum: Annotated[float, Interval(gt=0, le=1)] = 0.01  # crossq: BatchRenorm1d's running statistics
    renorm_warmup: Annotated[int, Ge(0)] = 10_000  # crossq: updates of plain batch norm before the renorm
    policy_noise: NonNegative = 0.2  # td3: target policy smoothing noise, in units of the action range
    noise_clip: NonNegative = 0.5  # td3
    alpha_init: Positive = 0.1  # the SAC family (sac, crossq, redq, tqc): initial entropy temperature
    lr_alpha: Positive = 3e-3  # the SAC family
    target_entropy: Optional[float] = None  # the SAC family: null = -action dim ("auto")

    def rules(self, at: str) -> None:
        if self.buffer_size < self.batch_size:
            raise ConfigError(
                f"{at}buffer_size", f"must be >= {at}batch_size ({self.batch_size}), got {self.buffer_size}"
            )
        if self.sigma_end > self.sigma_init:
            raise ConfigError(f"{at}sigma_end", f"must be <= {at}sigma_init ({self.sigma_init}), got {self.sigma_end}")
        if self.replay == "prioritized" and self.demo_fraction > 0:
            raise ConfigError(
                f"{at}replay", f"=prioritized cannot mix with {at}demo_fraction (its transitions have no priority)"
            )
        if self.n_step > 1 and self.demo_fraction > 0:
            raise ConfigError(f"{at}n_step", f"> 1 cannot mix with {at}demo_fraction (its transitions are 1-step)")
        for key in ("bc_pretrain_steps", "bc_weight", "demo_fraction"):
            if getattr(self, key) and not self.demo_oracle:
                raise ConfigError(at + key, f"> 0 needs {at}demo_oracle=<an oracle run dir of the training events>")


@dataclass
class LoggerConfig:
    backend: choice("wandb", "csv", "none") = "wandb"  # wandb (offline by default), TorchRL's CSV logger, or none
    project: Text = "eco_torchrl"  # wandb project
    # wandb: offline (runs land in <run dir>/wandb/offline-run-*; `wandb sync` uploads) | online
    mode: choice("offline", "online", "disabled") = "offline"
    progress: bool = True  # a progress line per validation on stdout
    # wandb group; null: a sweep's jobs (and a population's members) are grouped by their sweep,
    # "<config name>@<sweep dir>", each run named by its overrides (hydra.job.override_dirname)
    group: Optional[Text] = None


@dataclass
class ValStressConfig:
    """Validation scenarios from the stress generators (rl/validator.py), seeded apart from the
    stress suite's evaluation seeds (0, 1, 2, ...): each validation also drives ``n_per_family``
    scenarios of every family and counts stalled scenarios and avoidable collisions, each of which
    costs ``penalty`` in the selection score.  ``n_per_family=0``: off (the NGSIM validation events only).
    ``seed``: never one of the stress suite's evaluation seeds (``python -m eco_torchrl.stress seed=...``)."""

    # 9 families x 16 = 144 scenarios (the default, chosen on validation: docs/catch_up.md; 0: off)
    n_per_family: Annotated[int, Ge(0)] = 16
    seed: seeds("validation") = 1000  # the scenarios' seed (a validation seed)
    # the stress families validated
    families: names_of(STRESS_FAMILIES) = field(default_factory=lambda: list(STRESS_FAMILIES))
    penalty: NonNegative = 100.0  # score lost per stalled scenario or avoidable collision
    max_s: Positive = 120.0  # s: each scenario cut to this duration (the 10-minute family costs 5x the others)


@dataclass
class GeneralizationConfig:
    """The generalization report (stress/generalization.py): the policy beside IDM on ``n_per_family``
    scenarios of each stress family at ``seed`` (an evaluation seed: never one training or validation
    scenarios use), on the synthetic set's test split (``synthetic``) and on the data's test events."""

    n_per_family: Count = 200  # 8 families x 200 = 1,600 scenarios per model (the stress suite: 1,500 each)
    seed: seeds("evaluation") = 0  # the scenarios' seed (an evaluation seed)
    # the stress families driven
    families: names_of(STRESS_FAMILIES) = field(default_factory=lambda: list(SUITE_FAMILIES))
    synthetic: bool = True  # also the synthetic set's test split
    # fuel and energy models (fuel_models' names: vt_micro, hbefa4, fastsim:<vehicle>, power:<vehicle>) whose
    # per-km figures, and their ratios to IDM's, every set's rows carry (energy_per_km, energy_per_km_vs_idm)
    energy_models: List[Text] = field(default_factory=list)
    # each family's ceiling: the oracle (its end position at least IDM's behind the filter) on the first
    # oracle_scenarios scenarios of every family, solved by oracle_solver (ipopt | torch); each family row then
    # carries oracle_share, the block the ceilings (stress/ceiling.py). 0: off
    oracle_scenarios: Annotated[int, Ge(0)] = 0
    oracle_solver: choice("ipopt", "torch") = "ipopt"  # the ceilings' solver


# ---------------------------------------------------------------- the tools' own groups
@dataclass
class SumoOptions:
    # euler | ballistic | both (idm); policy: euler | ballistic
    step_method: choice(*SUMO_STEP_METHODS, "both") = "both"
    road_length: Positive = 10000.0  # m, longer than any event's distance (events <= 50.3 s)
    use_libsumo: bool = True  # False: TraCI over a socket (slower; for debugging)
    progress_every: Annotated[int, Ge(0)] = 100  # steps between progress lines (0: quiet)
    # m/s^2, IDM follower's SUMO emergencyDecel; None: -env.a_min (SUMO's passenger default: 9)
    emergency_decel: Optional[Positive] = None


@dataclass
class FalsifyConfig:
    method: choice("cmaes", "random") = "cmaes"  # cmaes (the cmaes package) | random
    generations: Count = 8  # CMA-ES generations per family
    popsize: Annotated[int, Ge(2)] = 64  # scenarios per generation, run as one env batch
    sigma: Positive = 0.3  # CMA-ES initial step size in the unit cube
    families: names_of(STRESS_FAMILIES) = field(default_factory=lambda: list(SUITE_FAMILIES))  # the families searched
    worst: Count = 5  # worst cases written per family
