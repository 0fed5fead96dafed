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

import dataclasses
import functools
import math
import numbers
import typing
from dataclasses import dataclass, field
from typing import Annotated, Dict, List, Optional

from annotated_types import Ge, Gt, Interval, Lt


# the constraints on a number field live on its type (``Annotated[float, Gt(0)]``), checked by pydantic
# when a config is validated (apps/config.py: field_checks); a float field is finite unless it says
# ``MAY_BE_INF``. A bound that names another field (a_min < a_max) is a cross-field rule, in apps/config.py.
class _MayBeInf:
    """The marker of a float field that takes +-inf (pydantic's ``AllowInfNan(True)`` when it is checked;
    nan never)."""

    def __repr__(self) -> str:
        return "MAY_BE_INF"


MAY_BE_INF = _MayBeInf()
Seed = Annotated[int, Interval(ge=0, le=2**32 - 1)]  # what numpy and torch accept as a seed
Positive = Annotated[float, Gt(0)]
NonNegative = Annotated[float, Ge(0)]
Fraction = Annotated[float, Interval(ge=0, le=1)]  # a share, 0..1
Count = Annotated[int, Ge(1)]


_BOUND_ERRORS = {"greater_than": "gt", "greater_than_equal": "ge", "less_than": "lt", "less_than_equal": "le"}
_OPS = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}


def _bounds(meta) -> dict:
    """The numeric bounds (gt, ge, lt, le) of a field's annotated-types constraints."""
    return {k: getattr(m, k) for m in meta for k in _OPS if getattr(m, k, None) is not None}


def _bound_why(v, bounds: dict, failed: str) -> str:
    """The interval when the field has a lower and an upper bound, else the bound it broke."""
    lo = next(((b, k) for k in ("gt", "ge") if (b := bounds.get(k)) is not None), None)
    hi = next(((b, k) for k in ("lt", "le") if (b := bounds.get(k)) is not None), None)
    if lo and hi:
        return f"must be in {'(' if lo[1] == 'gt' else '['}{lo[0]}, {hi[0]}{')' if hi[1] == 'lt' else ']'}, got {v}"
    return f"must be {_OPS[failed]} {bounds[failed]}, got {v}"


def _field_test(base: type, meta: tuple, optional: bool):
    """The test of one number or flag field: pydantic validates the value strictly against the field's
    type and constraints (1.0 is not an integer, true is not a number, a float is finite unless the field
    says ``MAY_BE_INF``); returns why the value is bad, or None."""
    from pydantic import AllowInfNan, TypeAdapter, ValidationError  # lazy: the first check builds the validators

    inf = AllowInfNan(any(m is MAY_BE_INF for m in meta))
    meta = tuple(m for m in meta if m is not MAY_BE_INF)
    finite = (inf,) if base is float else ()
    adapter = TypeAdapter(Annotated[(base, *finite, *meta)] if finite or meta else base)
    bounds = _bounds(meta)

    def test(v) -> Optional[str]:
        if v is None:
            return None if optional else ("must be true or false, got None" if base is bool else "must be set")
        if base is float and isinstance(v, float) and math.isnan(v):
            return f"must be a finite number, got {v}"
        if base is int and isinstance(v, numbers.Integral) and not isinstance(v, bool):
            v = int(v)  # a numpy integer is an integer
        try:
            adapter.validate_python(v, strict=True)
        except ValidationError as e:
            kind = e.errors()[0]["type"]
            if kind in _BOUND_ERRORS:
                return _bound_why(v, bounds, _BOUND_ERRORS[kind])
            if kind == "finite_number":
                return f"must be a finite number, got {v}"
            return {bool: f"must be true or false, got {v!r}", int: f"must be an integer, got {v!r}"}.get(
                base, f"must be a number, got {v!r}"
            )
        return None

    return test


@functools.cache
def field_tests(cls) -> dict:
    """Each number or flag field of the dataclass ``cls`` and its test (value -> why it is bad, or None),
    from the field's type and the constraints declared on it: the one home of a field's own bounds, read
    by the config checks (apps/config.py) and by the dataclasses' own (``field_error``)."""
    names = {f.name for f in dataclasses.fields(cls)}
    out = {}
    for name, t in typing.get_type_hints(cls, include_extras=True).items():
        if name not in names:
            continue
        optional = typing.get_origin(t) is typing.Union and type(None) in typing.get_args(t)
        if optional:
            rest = [a for a in typing.get_args(t) if a is not type(None)]
            if len(rest) != 1:
                continue
            t = rest[0]
        base, meta = (typing.get_args(t)[0], typing.get_args(t)[1:]) if typing.get_origin(t) is Annotated else (t, ())
        if base in (int, float, bool):
            out[name] = _field_test(base, meta, optional)
    return out


def field_error(obj) -> Optional[tuple[str, str]]:
    """(key, why) of the first number or flag field of the dataclass ``obj`` its constraints refuse, or None."""
    for k, test in field_tests(type(obj)).items():
        why = test(getattr(obj, k))
        if why is not None:
            return k, why
    return None


@functools.cache
def field_types(cls) -> dict:
    """Each field of dataclass ``cls`` and its plain type, the constraints stripped (``float``, ``int``,
    ``list``, ``Optional[float]``, ...)."""
    return typing.get_type_hints(cls)


SOURCES = ("synthetic", "ngsim", "files")  # data.source
SPLITS = ("paper", "random")  # data.split: how train / val / test are made
EVAL_SPLITS = ("train", "val", "test", "all")  # which events an evaluation walks (all: no split made)
# the names every choice may take: the one list each, read by the config checks and by the code that branches
EVAL_POLICIES = ("human", "idm", "all", "checkpoint", "mpc")  # evaluate.py policy=
# the trainer's wall-time parts (timing.json; their sum is a run's training wall): first_update, a part of
# update, and final_evaluation (the test rows and the generalization report after training) are beside them
WALL_PARTS = ("startup", "collect", "extend_log", "update", "validate", "checkpoint")
DEVICES = ("cpu", "cuda", "auto")  # device= of training and evaluation (auto: cuda where there is one)
NOISES = ("ou", "gaussian")  # agent.noise
LR_SCHEDULES = ("constant", "linear", "cosine")  # agent.lr_schedule
EXPORT_ACTORS = ("online", "target", "swa")  # agent.export_actor
OBS_NORM_ON = ("data", "mixture")  # agent.obs_norm_on
LOGGER_BACKENDS = ("wandb", "csv", "none")  # logger.backend
LOGGER_MODES = ("offline", "online", "disabled")  # logger.mode
GAP_UPDATES = ("trapezoid", "forward")  # env.gap_update
BUFFER_ACTIONS = ("applied", "policy")  # safety.buffer_action
ORACLE_GAP_RULES = ("safety", "headway")  # oracle.gap_rule
ORACLE_SOLVERS = ("ipopt", "torch")  # oracle.solver
STRESS_POLICIES = ("idm", "checkpoint")  # python -m eco_torchrl.stress policy=
STRESS_MODES = ("run", "falsify")  # python -m eco_torchrl.stress mode=
FALSIFY_METHODS = ("cmaes", "random")  # falsify.method
SUMO_MODES = ("idm", "policy")  # python -m eco_torchrl.sumo <mode>
SUMO_STEP_METHODS = ("euler", "ballistic")  # sumo.step_method (and both)
CALIBRATE_METHODS = ("cmaes", "gradient")  # calibrate.method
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


# ---------------------------------------------------------------- IDM (physics/idm.py)
class DeviceError(EcoError, ValueError):
    """A device that is not there (device=cuda without a GPU)."""


def resolve_device(name: str) -> str:
    """``device=cpu|cuda|auto`` as a torch device name: auto is cuda where torch sees a GPU, else cpu."""
    import torch  # lazy: params.py is read by every layer; torch only once a device is asked for

    if name not in DEVICES:
        raise DeviceError(f"device: must be one of {', '.join(DEVICES)}; got {name!r}")
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise DeviceError(
            "device: cuda asked for, but torch sees no GPU here (its build: "
            f"{torch.__version__}); use device=cpu or device=auto"
        )
    return name


class ParamError(EcoError, ValueError):
    """A bad IDM parameter: ``key`` names it, ``why`` says what is wrong."""

    def __init__(self, key: str, why: str):
        super().__init__(f"IDM parameter {key} {why}")
        self.key, self.why = key, why


PARAM_NAMES = ("v0", "T", "a", "b", "delta", "s0")  # the order of a parameter tensor's last dim


@dataclass
class IDMParams:
    """IDM parameters; also the typed schema of the ``idm`` config group (validated on construction)."""

    v0: Positive = 35.8446  # desired speed, m/s
    T: Positive = 1.0542  # desired time headway, s
    a: Positive = 0.8632  # max acceleration, m/s^2
    b: Positive = 0.1965  # comfortable deceleration, m/s^2
    delta: Positive = 1.4654  # acceleration exponent
    s0: NonNegative = 1.4038  # jam distance, m

    def __post_init__(self):
        bad = field_error(self)
        if bad:
            raise ParamError(*bad)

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
    pattern: str = "av"
    # the human drivers' IDM: a conf/idm name or a .yaml path (default: the GA-calibrated IDM of Zhu et al.)
    driver: str = "ngsim_ga"
    # the hardest a human car brakes (m/s^2, > 0): full braking on dry asphalt, mu*g with mu ~ 0.8, the
    # same physical limit as env.a_emergency (Treiber & Kesting 2013, ch. 15)
    b_max: Positive = 8.0

    def __post_init__(self):
        bad = field_error(self)
        if bad:
            raise ParamError(*bad)


# ---------------------------------------------------------------- safety layer (physics/safety.py)
@dataclass
class SafetyParams:
    """The safety layer; also the typed schema of the ``safety`` config group."""

    enabled: bool = True
    # Assumed hardest braking of the leader (m/s^2, > 0): a passenger car's full braking on dry
    # asphalt, mu*g with mu ~ 0.8 (Treiber & Kesting 2013, "Traffic Flow Dynamics", ch. 15);
    # the same figure as env.a_emergency: the leader can brake as hard as the follower can.
    leader_decel: Positive = 8.0
    # Follower response time tau (s): sensing-to-brake latency of an automated controller. RSS
    # leaves rho as a parameter; 0.2-0.5 s is the usual range for automated vehicles. The
    # filter's invariance holds for any tau >= 0; tau adds a margin of tau*v.
    reaction_time: NonNegative = 0.3
    # Standstill gap s0 (m): the jam distance of the IDM as published (Treiber, Hennecke &
    # Helbing 2000: s0 = 2 m); SUMO's default minGap is 2.5 m.
    standstill_gap: NonNegative = 2.0
    # How the filter enters DDPG (see README, "Safety layer"): the replay buffer stores the
    # action the env applied (``applied``) or the policy's own (``policy``)...
    buffer_action: str = "applied"
    # ...and each intervention costs ``penalty`` x (a_policy - a_applied) [m/s^2] of reward.
    penalty: NonNegative = 0.0


# ---------------------------------------------------------------- MPC (control/mpc.py)
class FromConfig:
    """``from_cfg(node)``: the dataclass from a config node (keys it does not have are ignored,
    missing ones keep their defaults), then its own ``check()`` (ValueError on a bad value)."""

    @classmethod
    def from_cfg(cls, cfg):
        p = cls(**{k: cfg[k] for k in cls.__dataclass_fields__ if k in cfg})
        p.check()
        return p


@dataclass
class MPCParams(FromConfig):
    # "theirs": the MPC of Zhu et al. (2020), whose settings these defaults reproduce
    name: str = "mpc"  # the row name in metrics.json / table.md
    horizon: Annotated[int, Ge(2)] = 10  # steps of env.dt (0.1 s): N = 10 (theirs)
    headway: Positive = 1.2  # s, desired time gap h: desired spacing = h v + standstill (theirs: hdw = 1.2, d0 = 0)
    standstill: NonNegative = 0.0  # m, d0
    gap_scale: Positive = 10.0  # m, normalises the spacing error (theirs: xr_max = 10)
    rel_scale: Positive = 8.0  # m/s, normalises the relative speed (theirs: vr_max = 8)
    jerk_scale: Positive = 60.0  # m/s^3, normalises the jerk (theirs: jerk_max = 60; a normaliser, not a bound)
    w_gap: NonNegative = 1.0  # weights (theirs: all 1)
    w_rel: NonNegative = 1.0
    w_jerk: NonNegative = 1.0
    jerk_prev: bool = False  # also penalise u_0 - a_prev, the jump from the last applied acceleration (not theirs)
    v_max: Positive = 41.0  # m/s, speed bound over the horizon (theirs)
    gap_min: NonNegative = 0.0  # m, predicted spacing >= gap_min (theirs: xr >= 0), soft here (see slack_*)
    slack_l1: NonNegative = 10.0  # exact-penalty cost of the spacing slack: per m ...
    slack_l2: Positive = 1.0  # ... and per m^2
    w_fuel: NonNegative = 0.0  # > 0: the eco variant (conf/mpc/eco.yaml)
    # s of the leader's future the controller is told (a V2V preview: physics/observation.py's preview rule,
    # the last recorded speed held past the event's end); 0: the leader is assumed to keep its current speed.
    # Over a horizon longer than the preview, the last previewed speed is held.
    preview_s: NonNegative = 0.0
    # m/s: the preview's forecast error, Gaussian with std preview_noise x sqrt(look-ahead in s) per point,
    # drawn afresh at every step from a generator seeded preview_seed (0: the true future)
    preview_noise: NonNegative = 0.0
    preview_seed: int = 0
    fuel_v_max: Positive = 22.0  # m/s, top of the fuel surrogate's fit grid (the training events' top speed: 21.2)
    fuel_deg: Annotated[int, Interval(ge=0, le=5)] = 3  # polynomial degree in v of the surrogate's coefficients
    # OSQP tolerances. eps_rel = 0: a relative tolerance scales with |q| (the slack cost) and, over the
    # Hessian's smallest eigenvalue (0.007), left errors of 0.05 m/s^2 in u
    eps_abs: Positive = 1e-4
    eps_rel: NonNegative = 0.0
    max_iter: Count = 10000
    polish: bool = True  # OSQP polishing (an active-set refinement): the solution exact to ~1e-6 m/s^2

    def check(self) -> None:
        """ValueError 'mpc.<key>: why' for a value the controller cannot use (its fields' own constraints)."""
        bad = field_error(self)
        if bad:
            raise ValueError(f"mpc.{bad[0]}: {bad[1]}")


# ---------------------------------------------------------------- oracle (control/oracle/problem.py)
ORACLE_FILE = "oracle_trajectories.pt"  # an oracle run dir's plans (control/oracle/trajectories.py writes it)


@dataclass
class OracleParams(FromConfig):
    """The ``oracle`` config node (conf/oracle.yaml)."""

    gap_rule: str = "safety"  # safety (physics.safety.required_gap) | headway (s0 + h_min v)
    s0: NonNegative = 2.0  # m, headway rule only: IDM jam distance (Treiber et al. 2000), as safety.standstill_gap
    h_min: NonNegative = 1.0  # s, headway rule only
    jerk_max: Positive = 2.5  # m/s^3: ISO 15622 (ACC) comfort limit on the rate of change of acceleration
    end_margin_m: NonNegative = 0.0  # m the follower may end behind the human
    slack_penalty: Positive = 100.0  # mL per m and step of gap-rule relaxation
    fuel_blend: Positive = 0.05  # m/s^2, tanh width between VT-Micro's a>=0 and a<0 polynomials (solvers only)
    solver: str = "ipopt"  # ipopt | torch
    # the energy minimised: vt_micro, or power:<vehicle> (a real vehicle's power model, its kinetic energy
    # counted at what braking recovers: physics/vehicle_energy.py; torch solver only)
    objective: str = "vt_micro"
    n_jobs: Count = 2  # IPOPT: joblib processes
    max_iter: Count = 3000  # IPOPT iterations per event
    tol: Positive = 1e-8  # IPOPT tolerance
    compare_events: Annotated[int, Ge(0)] = (
        20  # solve the first k events with the other solver too and report the difference
    )
    torch_outer: Count = 6  # torch solver: augmented-Lagrangian rounds
    torch_inner: Count = 200  # L-BFGS iterations per round
    torch_rho: Positive = 100.0  # initial penalty weight
    torch_coarse: Count = 10  # first stage: plan linear between knots this many steps apart (1: no coarse stage)
    check_tol: Positive = 1e-3  # constraint tolerance of the replay check (the env runs in float32)

    def check(self) -> None:
        if self.gap_rule not in ORACLE_GAP_RULES:
            raise ValueError(f"gap_rule: must be one of {', '.join(ORACLE_GAP_RULES)}; got {self.gap_rule!r}")
        if self.solver not in ORACLE_SOLVERS:
            raise ValueError(f"solver: must be one of {', '.join(ORACLE_SOLVERS)}; got {self.solver!r}")
        if self.objective != "vt_micro" and not self.objective.startswith("power:"):
            raise ValueError(f"objective: must be vt_micro or power:<vehicle>; got {self.objective!r}")
        if self.objective != "vt_micro" and (self.solver != "torch" or self.compare_events):
            raise ValueError(
                f"objective: {self.objective!r} is solved by the torch solver only "
                "(oracle.solver=torch oracle.compare_events=0: IPOPT minimises VT-Micro)"
            )
        bad = field_error(self)
        if bad:
            raise ValueError(f"{bad[0]}: {bad[1]}")


# ---------------------------------------------------------------- the simulator (env/car_following.py)
@dataclass
class EnvConfig:
    """The ``env`` config group: the one home of the simulator's settings and their defaults.

    ``conf/env/default.yaml`` selects the group and sets nothing; ``CarFollowingEnv``, the safety
    filter and the oracle's rules read a (possibly partial) ``env`` node through ``merged``.
    """

    dt: Positive = 0.1  # s, NGSIM's sampling interval and the simulation step
    a_min: float = -2.0  # m/s^2, action bound (Zhu et al. 2020 code; its comments say +-3)
    a_max: float = 2.0
    # m/s^2: full braking on dry asphalt, mu*g with mu ~ 0.8 (Treiber & Kesting 2013, "Traffic Flow
    # Dynamics", ch. 15; SUMO's passenger emergencyDecel is 9). Only the safety filter brakes below
    # a_min; the policy acts within [a_min, a_max].
    a_emergency: float = -8.0
    v_min: NonNegative = 0.01  # m/s, speed floor (0 behind the safety filter: a follower behind it may stop)
    # trapezoid (paper): gap' = gap + dt*(rel+rel')/2; forward: gap' = gap + dt*rel' (the data files' convention)
    gap_update: str = "trapezoid"
    fuel_a_min: float = -1.5  # m/s^2, VT-Micro validity clip (its cubic terms explode outside)
    fuel_a_max: float = 3.0
    # train-mode resets only: this share of the episodes starts the follower far behind, gap +
    # U(0, far_start_gap) m and speed x U(0, 1) (from rest to the recorded speed), so that training
    # sees the states of a leader that pulled away (0: every episode starts at the record's state)
    far_start_prob: Fraction = 0.0
    far_start_gap: NonNegative = 150.0  # m
    # what the actor observes (physics/observation.py): the base state v, gap, rel, then any of accel (the
    # last applied acceleration), lead_accel (the leader's, over the last step), lead_speed_past (the
    # leader's speeds over the last obs_past steps), lead_preview (its next preview_s seconds). Checkpoints
    # carry it; evaluations take it from there.
    obs: list = field(default_factory=lambda: list(OBS_BASE))
    obs_past: Annotated[int, Ge(0)] = 5  # steps of lead_speed_past
    # lead_preview (a V2V preview of the leader): its speeds at preview_points look-aheads evenly spaced over
    # the next preview_s seconds, as offsets from its speed now (physics/observation.py; past an event's end
    # the last recorded speed is held)
    preview_s: NonNegative = 5.0
    preview_points: Annotated[int, Ge(1)] = 5
    # m/s: the actor's preview as a V2V forecast rather than the truth: each point off by Gaussian noise of std
    # preview_noise x sqrt(look-ahead in s) (the MPC's rule), from each replica's own generator (seeded with
    # its events' seed; kept in checkpoints). 0: the true future. Not part of a checkpoint's observation: an evaluation's env.preview_noise says what forecast
    # its policy gets.
    preview_noise: NonNegative = 0.0
    # s: the forecast error's correlation time: each point's error an AR(1) process from step to step
    # (coefficient exp(-dt / preview_noise_corr_s), the same std), drawn from its stationary law when an
    # episode starts, so that a message stays off in the same direction for about this long. 0: drawn afresh
    # at every step.
    preview_noise_corr_s: NonNegative = 0.0
    num_envs: Count = 128  # events stepped as one batch in training (chosen on validation: docs/training.md)
    eval_batch: Count = 1024  # batch of an evaluation (walks every event exactly once)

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
        cast = {float: float, int: int, str: str, list: lambda x: [str(n) for n in x]}
        return cls(**{k: cast[t](cfg[k]) for k, t in field_types(cls).items() if k in cfg})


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
MIXTURE_KINDS = ("data", "synthetic", "stress")


def seed_in(use: str, seed: int, key: str) -> int:
    """``seed`` if it lies in ``SEED_RANGES[use]`` (evaluation and validation may share theirs: a
    validation-seed stress suite is how variants are compared), else ValueError naming ``key``."""
    allowed = [SEED_RANGES[use]] + ([SEED_RANGES["validation"]] if use == "evaluation" else [])
    if not any(lo <= int(seed) < hi for lo, hi in allowed):
        ranges = " or ".join(f"[{lo}, {hi})" for lo, hi in allowed)
        raise ValueError(
            f"{key}: a {use} seed must be in {ranges} (training, validation and evaluation scenarios "
            f"never share a seed: params.SEED_RANGES), got {seed}"
        )
    return int(seed)


@dataclass
class MixtureComponent:
    """One part of a training mixture (``data.mixture``): where its events come from and its share of the
    training episodes. ``kind``: ``data`` (the configured data's training events), ``synthetic`` (``n``
    events of the embedded HDM generator) or ``stress`` (``n`` scenarios of each of ``families``, cut to
    ``max_s``). ``seed``: the generator's, in the training range (>= 2000, ``SEED_RANGES``)."""

    kind: str = "data"
    weight: float = 1.0  # share of the resets drawn from this component (the weights are normalised)
    n: int = 200  # synthetic: events; stress: scenarios per family
    seed: int = 2000  # synthetic, stress
    families: list = field(default_factory=lambda: list(SUITE_FAMILIES))  # stress only
    max_s: float = 120.0  # stress: each scenario cut to this duration (s)

    def check(self, where: str) -> None:
        if self.kind not in MIXTURE_KINDS:
            raise ValueError(f"{where}.kind: must be one of {', '.join(MIXTURE_KINDS)}, got {self.kind!r}")
        if not self.weight > 0:
            raise ValueError(f"{where}.weight: must be > 0, got {self.weight}")
        if self.kind != "data":
            if self.n < 1:
                raise ValueError(f"{where}.n: must be >= 1, got {self.n}")
            seed_in("training", self.seed, f"{where}.seed")
        if self.kind == "stress":
            bad = [f for f in self.families if f not in STRESS_FAMILIES]
            if bad or not self.families:
                raise ValueError(
                    f"{where}.families: choose from {', '.join(STRESS_FAMILIES)}, got {list(self.families)}"
                )
            if not self.max_s > 1:
                raise ValueError(f"{where}.max_s: must be > 1 s, got {self.max_s}")


@dataclass
class DataConfig:
    source: str = "synthetic"  # synthetic | ngsim | files
    dir: Optional[str] = None  # ngsim only; default ${oc.env:ECO_TORCHRL_DATA,...}
    files: list = field(default_factory=list)  # files only: .npz (values + offsets), .npy (pickled) or .mat paths
    split: str = "random"  # paper | random (how train/val/test are made; evaluate's split=all takes every event)
    train_ratio: Annotated[float, Interval(gt=0, lt=1)] = 0.7
    split_seed: Seed = 0
    val_fraction: Annotated[float, Interval(gt=0, lt=1)] = 0.1  # of the training events, for model selection
    min_length: Annotated[int, Ge(2)] = 20  # steps; shorter events are an error
    n_events: Count = 600  # synthetic only
    synthetic_seed: Seed = 0  # synthetic only
    # the training distribution: empty = the training events alone (uniform); else each reset draws a
    # component with its weight, then one of its events uniformly (data/mixture.py). Validation and test
    # stay the configured data's.
    mixture: List[MixtureComponent] = field(default_factory=list)


@dataclass
class AgentConfig:
    """The ``agent`` group: DDPG's defaults (TorchRL DDPGLoss + SoftUpdate, the paper's algorithm; the
    network and batch sizes chosen with ``python -m eco_torchrl.bench train``, docs/training.md);
    conf/agent/td3.yaml and sac.yaml set what those algorithms change."""

    algo: str = "ddpg"  # the paper's; the registry's modules: rl/algorithms/<algo>.py, conf/agent/<algo>.yaml
    actor_hidden: list = field(default_factory=lambda: [64, 64])
    critic_hidden: list = field(default_factory=lambda: [64, 64])
    lr_actor: Positive = 1e-4
    lr_critic: Positive = 1e-3
    lr_schedule: str = "constant"  # constant | linear | cosine: both learning rates, over the frame budget
    lr_end: Fraction = 0.0  # final learning rate / initial one (linear, cosine)
    gamma: Annotated[float, Interval(ge=0, lt=1)] = 0.99
    tau: Annotated[float, Interval(gt=0, le=1)] = 0.005
    batch_size: Count = 256
    buffer_size: int = 200_000
    frames_per_batch: Count = 1280  # = env.num_envs (128) x 10 steps
    updates_per_batch: Count = 32  # update-to-data ratio 32/1280 = 0.025 (docs/training.md)
    warmup_frames: Annotated[int, Ge(0)] = 5_120
    noise: str = "ou"  # ou | gaussian (ddpg, td3; sac explores with its own stochastic actor)
    sigma_init: Positive = 1.096  # m/s^2: standard deviation of the noise (ou: of its stationary law)
    sigma_end: NonNegative = 0.0913  # m/s^2, after anneal_frac of the frame budget
    # s: correlation time of the OU noise; it starts at 0 each episode, so within a 23 s event it reaches only
    # ~0.5-0.8 of sigma (train/noise_std logs the spread really added)
    ou_corr_time: Positive = 66.6
    anneal_frac: Fraction = 0.6  # of the frame budget
    obs_norm: bool = True
    # the events the normalisation statistics come from: data (the data's training events) | mixture (every
    # event of data.mixture: speeds and gaps the data never reaches get their own scale)
    obs_norm_on: str = "data"
    # m: the gap the actor and critic observe is capped here (a range-limited gap sensor, builders.GapRange):
    # beyond it every gap looks the same, so the policy never extrapolates in gap (the training events never
    # exceed 88 m). The safety filter, the reward and every metric keep the true gap. .inf: no cap.
    obs_gap_max: Annotated[float, Gt(0), MAY_BE_INF] = 100.0
    grad_clip: NonNegative = 10.0
    # learning from the oracle (rl/levers/demonstrations.py): an oracle run dir solved on this run's training events
    # (python -m eco_torchrl.oracle split=train with the run's data settings; any other events are refused)
    demo_oracle: Optional[str] = None
    bc_pretrain_steps: Annotated[int, Ge(0)] = 0  # behaviour-cloning steps of the actor on its pairs before RL
    bc_lr: Positive = 1e-3  # the pretraining's Adam
    # TD3+BC-style term in the actor loss: bc_weight x mean (pi(s) - a_oracle)^2 on agent.batch_size pairs,
    # decaying linearly to 0 over bc_anneal_frac of the frame budget
    bc_weight: NonNegative = 0.0
    bc_anneal_frac: Fraction = 0.5
    # DDPGfD-style demonstrations in the replay: this share of every member's replay batch drawn from the oracle's
    # transitions (its commands with the env's reward for the member's weights), decaying linearly to 0 over
    # demo_anneal_frac of the frame budget
    demo_fraction: Annotated[float, Ge(0), Lt(1)] = 0.0
    demo_anneal_frac: Fraction = 0.5
    export_actor: str = "swa"  # online | target | swa: the actor validated, selected and saved as the policy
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


@dataclass
class LoggerConfig:
    backend: str = "wandb"  # wandb | csv | none
    project: str = "eco_torchrl"
    mode: str = "offline"  # wandb: offline (runs land in <run dir>/wandb/offline-run-*; `wandb sync` uploads) | online
    progress: bool = True
    # wandb group; null: a sweep's jobs (and a population's members) are grouped by their sweep,
    # "<config name>@<sweep dir>", each run named by its overrides (hydra.job.override_dirname)
    group: Optional[str] = None


@dataclass
class ValStressConfig:
    """Validation scenarios from the stress generators (rl/validator.py), seeded apart from the
    stress suite's evaluation seeds (0, 1, 2, ...): each validation also drives ``n_per_family``
    scenarios of every family and counts stalled scenarios and avoidable collisions, each of which
    costs ``penalty`` in the selection score.  ``n_per_family=0``: off (the NGSIM validation events only).
    ``seed``: never one of the stress suite's evaluation seeds (``python -m eco_torchrl.stress seed=...``)."""

    n_per_family: Annotated[int, Ge(0)] = (
        16  # 9 families x 16 = 144 scenarios (the default, chosen on validation: docs/catch_up.md; 0: off)
    )
    seed: Seed = 1000
    families: list = field(default_factory=lambda: list(STRESS_FAMILIES))
    penalty: NonNegative = 100.0
    max_s: Positive = 120.0  # s: each scenario cut to this duration (the 10-minute family costs 5x the others)


@dataclass
class GeneralizationConfig:
    """The generalization report (stress/generalization.py): the policy beside IDM on ``n_per_family``
    scenarios of each stress family at ``seed`` (an evaluation seed: never one training or validation
    scenarios use), on the synthetic set's test split (``synthetic``) and on the data's test events."""

    n_per_family: Count = 200  # 8 families x 200 = 1,600 scenarios per model (the stress suite: 1,500 each)
    seed: int = 0
    families: list = field(default_factory=lambda: list(SUITE_FAMILIES))
    synthetic: bool = True
    # fuel and energy models (fuel_models' names: vt_micro, hbefa4, fastsim:<vehicle>, power:<vehicle>) whose
    # per-km figures, and their ratios to IDM's, every set's rows carry (energy_per_km, energy_per_km_vs_idm)
    energy_models: list = field(default_factory=list)
    # each family's ceiling: the oracle (its end position at least IDM's behind the filter) on the first
    # oracle_scenarios scenarios of every family, solved by oracle_solver (ipopt | torch); each family row then
    # carries oracle_share, the block the ceilings (stress/ceiling.py). 0: off
    oracle_scenarios: Annotated[int, Ge(0)] = 0
    oracle_solver: str = "ipopt"


# ---------------------------------------------------------------- the tools' own groups
@dataclass
class SumoOptions:
    step_method: str = "both"  # euler | ballistic | both (idm); policy: euler | ballistic
    road_length: Positive = 10000.0  # m, longer than any event's distance (events <= 50.3 s)
    use_libsumo: bool = True  # False: TraCI over a socket (slower; for debugging)
    progress_every: Annotated[int, Ge(0)] = 100  # steps between progress lines (0: quiet)
    emergency_decel: Optional[Positive] = (
        None  # m/s^2, IDM follower's SUMO emergencyDecel; None: -env.a_min (SUMO's passenger default: 9)
    )


@dataclass
class FalsifyConfig:
    method: str = "cmaes"  # cmaes (the cmaes package) | random
    generations: Count = 8
    popsize: Annotated[int, Ge(2)] = 64  # scenarios per generation, run as one env batch
    sigma: Positive = 0.3  # CMA-ES initial step size in the unit cube
    families: list = field(default_factory=lambda: list(SUITE_FAMILIES))
    worst: Count = 5  # worst cases written per family


DEFAULT_BOUNDS = {  # search box, per parameter [lo, hi]
    "v0": [10.0, 45.0],
    "T": [0.3, 3.0],
    "a": [0.1, 4.0],
    "b": [0.1, 5.0],
    "delta": [1.0, 8.0],
    "s0": [0.1, 6.0],
}


@dataclass
class CalibrateOptions(FromConfig):
    method: str = "cmaes"  # cmaes | gradient
    generations: Count = 60  # cmaes
    population: Count = 16  # cmaes candidates per generation (one batch)
    sigma: Positive = 0.2  # cmaes initial step, as a share of each bound's width
    iterations: Count = 60  # gradient: Adam steps
    lr: Positive = 0.1  # gradient: Adam learning rate on the unconstrained parameters
    w_speed: NonNegative = 1.0
    collision_penalty: NonNegative = 10.0
    bounds: Dict[str, List[float]] = field(default_factory=lambda: {k: list(v) for k, v in DEFAULT_BOUNDS.items()})
    out: Optional[str] = None  # default conf/idm/calibrated_<data.source>.yaml
    threads: Count = 1

    def check(self) -> None:
        """ValueError 'calibrate.<key>: why' for a search box or a population the fit cannot use."""
        b = dict(self.bounds)
        if set(b) != set(PARAM_NAMES):
            raise ValueError(f"calibrate.bounds: needs exactly the keys {', '.join(PARAM_NAMES)}, got {', '.join(b)}")
        for k in PARAM_NAMES:
            if len(b[k]) != 2 or not b[k][0] < b[k][1]:
                raise ValueError(f"calibrate.bounds.{k}: must be [lo, hi] with lo < hi, got {list(b[k])}")
            floor = 0.0 if k == "s0" else 1e-6
            if b[k][0] < floor:
                raise ValueError(f"calibrate.bounds.{k}: lower bound {b[k][0]} must be >= {floor}")
        if self.method == "cmaes" and self.population < 4:
            raise ValueError(f"calibrate.population: CMA-ES needs >= 4 candidates, got {self.population}")
