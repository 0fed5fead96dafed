"""A TensorDict-native batched car-following environment: B events advance in one tensor step."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..data import DataError, EventSet
from ..params import EnvConfig
from ..physics import realised_accel, step_kinematics, time_headway, ttc
from ..physics.fuel_models import fuel_rate
from ..physics.observation import ObsSpec, lead_preview, observation, preview_noise_std
from ..physics.platoon import drivers_step, equilibrium_gap
from ..physics.reward import RewardParams, reward, slot_params

INDICATORS = ("fuel", "jerk", "ttc", "headway")


class Transition(NamedTuple):
    """One step of the env's physics (``transition``), every field [B]: the new state, the realised
    acceleration, the indicators, the collision flag and the reward; ``behind``: the human drivers'
    new (v [B, K], gap [B, K]) behind the car, or None."""

    v: torch.Tensor
    gap: torch.Tensor
    rel: torch.Tensor
    accel: torch.Tensor
    fuel: torch.Tensor
    jerk: torch.Tensor
    ttc: torch.Tensor
    headway: torch.Tensor
    collision: torch.Tensor
    reward: torch.Tensor
    behind: tuple | None


def transition(
    v,
    gap,
    rel,
    a,
    a_prev,
    v_lead_next,
    dt,
    v_min,
    gap_update,
    fuel_a_min,
    fuel_a_max,
    p: RewardParams,
    lead_jump=None,
    behind=None,
):
    """The env's physics for one step, a pure function: new state, the realised acceleration,
    indicators and reward.  ``a`` is the command; ``a_real`` what the car did (``realised_accel``: the
    command unless the speed floor bound), and fuel, jerk (against ``a_prev``, the previous realised
    acceleration) and the reward read ``a_real``.  ``lead_jump``: a gap change the lead's speed does not
    explain (a cut-in or cut-out), or None.  ``behind``: (v [B, K], gap [B, K], the drivers' IDMParams,
    b_max) of human drivers behind the car (``physics/platoon.py``), stepped with it; their mean fuel rate
    enters the reward's string term. Returns the ``Transition``."""
    v_n, gap_n, rel_n = step_kinematics(v, gap, rel, a, v_lead_next, dt, v_min, gap_update)
    a_real = realised_accel(v, a, v_n, dt)
    if lead_jump is not None:
        gap_n = gap_n + lead_jump
    fuel = fuel_rate(p.fuel_model, v, a_real, fuel_a_min, fuel_a_max)  # the reward's model (default VT-Micro)
    jerk = (a_real - a_prev) / dt
    ttc_n = ttc(gap_n, rel_n)
    h_n = time_headway(gap_n, v_n)
    collision = gap_n < 0
    behind_n = fuel_behind = None
    if behind is not None:
        bv, bgap, driver, b_max = behind
        ahead = torch.cat([v[:, None], bv[:, :-1]], dim=1)
        bv_n, bgap_n, _, ba = drivers_step(bv, bgap, ahead, v_n, driver, b_max, dt, gap_update)
        fuel_behind = fuel_rate(p.fuel_model, bv, ba, fuel_a_min, fuel_a_max).mean(1)
        behind_n = (bv_n, bgap_n)
    r = reward(ttc_n, h_n, jerk, fuel, collision, p, gap=gap_n, v=v_n, accel=a_real, fuel_behind=fuel_behind)
    return Transition(v_n, gap_n, rel_n, a_real, fuel, jerk, ttc_n, h_n, collision, r, behind_n)


PREVIEW_NOISE_SEED = 7_919  # the preview noise's generator: the env's seed + this (apart from the event draws')


def _states(gens: list, replica: int | None):
    """The states of per-replica generators: a list, or replica ``replica``'s."""
    return [g.get_state() for g in gens] if replica is None else gens[replica].get_state()


def _restore(gens: list, state, replica: int | None) -> None:
    """Put back ``_states``' result: a list (every replica), or one replica's."""
    if replica is not None:
        gens[replica].set_state(state)
        return
    for g, st in zip(gens, state, strict=True):
        g.set_state(st)


class CarFollowingEnv(EnvBase):
    """The follower of B car-following events; the lead replays its recorded speed.

    Observation ``observation``: the features of ``env.obs`` (``physics/observation.py``), by default
    (follower speed, gap, relative speed), float32 [B, 3]: the columns ``OBS_KEYS``, ``OBS_DIM`` wide
    (``env.obs_dim`` reads the width from the spec, ``ACTION_DIM`` the action's); ``state`` holds
    (v, gap, rel), never normalised: what a safety filter reads; also ``event``
    and ``t`` (which event and step each slot is at) and the per-step indicators ``fuel`` (of
    ``reward.fuel_model``, in its native unit: VT-Micro mL/s, PHEMlight5 g/s; at (v_t, a_t)),
    ``jerk`` (m/s^3, of the realised accelerations), ``ttc``, ``headway``
    (s, of the new state) and ``collision``.  Action: acceleration [B, 1], clamped to
    ``[a_min, a_max]``; ``accel`` is the acceleration the car realised over the step (the command
    unless the speed floor bound: 0 for a car held at standstill), and everything the env rewards,
    records (``recorded["accel"]``; the command is ``recorded["accel_cmd"]``) and reports reads it.
    Collision (gap < 0) is ``terminated``; the end of the
    recorded event is ``truncated``.

    ``safety_filter=True`` pairs the env with a safety filter (``eco_torchrl.env.safety``): the action
    may then go down to ``env.a_emergency`` (emergency braking) and the speed floor is 0 (a
    follower behind the filter can stop and hold), and the filter's flags ``shield_active`` and
    ``emergency_brake`` are recorded.  A recorded gap jump of the event (``lead_jump``: a cut-in
    or cut-out) is added to the simulated gap at its step.

    ``env.compile=true`` compiles the step's arithmetic (``_advance``: the transition, the dones, the
    observation) with torch.compile; TorchRL's ``compile={"warmup": 5}`` constructor argument compiles the
    whole ``step_and_maybe_reset`` (partial resets included: it recompiles, ``python -m eco_torchrl.bench
    env`` measures both).

    ``env_cfg``: the ``env`` config node, maybe partial: what it leaves out is ``EnvConfig``'s
    default (``eco_torchrl/params.py``, the one home of those numbers); ``batch_size`` None takes
    its ``num_envs``.

    ``mode="train"``: each reset slot draws a random event (uniformly, or with ``weights`` [N], each
    event's chance: a training mixture, ``data/mixture.py``; seeded, see ``set_seed``; ``rng_state``
    and ``set_rng_state`` save and restore the draw, e.g. in a checkpoint).
    ``mode="eval"``: slots walk every event exactly once in order; slots left
    without an event idle (``active`` False) until ``all_done``; with
    ``record=True`` the trajectories are written to ``self.recorded``.

    ``replicas=R``: R replicas of ``batch_size`` slots in one batch of R x batch_size, replica-major (slot
    s is replica s // batch_size's). Each replica has its own event draws (``set_replica_seeds``: one
    generator each, so a replica's draws do not depend on the others), may have its own reward weights
    (``reward_cfg`` a list, one config per replica: only the weights ``physics.reward.WEIGHTS`` may
    differ) and, in eval mode, walks every event itself: ``recorded`` then holds R x N rows, replica r's
    events at rows r*N .. r*N + N - 1 (``rollout.split_replicas``). A population trains its members as
    replicas (``rl/population.py``); one replica is the plain env.
    """

    OBS_KEYS = ("v", "gap", "rel")  # the columns of ``observation`` and ``state``, in order
    OBS_DIM = len(OBS_KEYS)
    ACTION_DIM = 1  # the acceleration

    def __init__(
        self,
        events: EventSet,
        reward_cfg=None,
        env_cfg=None,
        batch_size: int | None = None,
        mode: str = "train",
        seed: int = 0,
        record: bool = False,
        device="cpu",
        dtype=torch.float32,
        safety_filter: bool = False,
        weights: torch.Tensor | None = None,
        replicas: int = 1,
        behind: tuple | None = None,
    ):
        e = EnvConfig.merged(env_cfg)
        batch_size = e.num_envs if batch_size is None else batch_size
        if int(replicas) < 1:
            raise ValueError(f"replicas must be >= 1, got {replicas}")
        self.replicas, self.per_replica = int(replicas), int(batch_size)
        super().__init__(
            device=device, batch_size=torch.Size([batch_size * self.replicas]), allow_done_after_reset=False
        )
        if mode not in ("train", "eval"):
            raise ValueError(f"mode must be 'train' or 'eval', got {mode!r}")
        if len(events) == 0:
            raise DataError("CarFollowingEnv needs at least one event")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.events = events
        self.mode = mode
        self.record = record
        # each slot's replica
        self.replica_of = torch.arange(batch_size * self.replicas, device=device) // batch_size
        if isinstance(reward_cfg, (list, tuple)):  # one per replica
            self.p = slot_params(list(reward_cfg), self.replica_of, device)
        else:
            self.p = RewardParams.from_cfg(reward_cfg) if reward_cfg is not None else RewardParams()
        self.cfg = e
        self.dt, self.a_min, self.a_max, self.a_emergency = e.dt, e.a_min, e.a_max, e.a_emergency
        self.safety_filter = bool(safety_filter)
        self.v_min, self.fuel_a_min, self.fuel_a_max, self.gap_update = (
            e.v_min,
            e.fuel_a_min,
            e.fuel_a_max,
            e.gap_update,
        )
        # what the env applies: the policy's bounds, or down to the emergency bound behind a filter
        self._a_lo = min(self.a_emergency, self.a_min) if self.safety_filter else self.a_min
        self._v_floor = 0.0 if self.safety_filter else self.v_min
        self._dtype = dtype
        td = events.td
        self.N, self.T = td["v"].shape
        self._T_t = torch.tensor(self.T, device=device)  # (a tensor: a compiled step does not specialise on it)
        if int(events.length.min()) < 2:
            raise DataError("every event needs at least 2 steps")
        self.v_lead = td["v_lead"].to(device, dtype)
        self._v_lead_flat = self.v_lead.reshape(-1)
        self._jump_flat = td["lead_jump"].to(device, dtype).reshape(-1) if events.has_lead_jumps else None
        self.length = events.length.to(device)
        self.init_state = torch.stack([td[k][:, 0] for k in self.OBS_KEYS], -1).to(device, dtype)
        self.init_accel = events.initial_accel(self.dt).to(device, dtype)
        self.obs_spec = ObsSpec.of(e)
        self.obs_names = self.obs_spec.names
        self._base_obs = self.obs_names == self.OBS_KEYS  # the observation is the state itself
        self._obs_width = self.obs_spec.width
        self._lead_h = torch.arange(self.obs_spec.history + 1, device=device)  # j of v_lead[t-j]
        self._preview = torch.tensor(self.obs_spec.preview_steps(self.dt), dtype=torch.long, device=device)
        self._preview_std = None  # env.preview_noise: the forecast error's std at each look-ahead
        if self._preview.numel() and e.preview_noise > 0:
            self._preview_std = preview_noise_std(self._preview.cpu(), self.dt, e.preview_noise).to(device, dtype)
        # the error's AR(1) coefficient from one step to the next (env.preview_noise_corr_s; 0: white)
        self._noise_rho = math.exp(-self.dt / e.preview_noise_corr_s) if e.preview_noise_corr_s > 0 else 0.0
        B = batch_size * self.replicas
        z = lambda dt_=dtype: torch.zeros(B, device=device, dtype=dt_)  # noqa: E731
        self._ev, self._t, self._len = z(torch.long), z(torch.long), z(torch.long)
        self._v, self._gap, self._rel, self._a_prev = z(), z(), z(), z()
        self.active = torch.ones(B, dtype=torch.bool, device=device)
        self._next = torch.zeros(self.replicas, dtype=torch.long, device=device)  # eval mode: each replica's next event
        self._rngs = [torch.Generator(device="cpu") for _ in range(self.replicas)]
        # the preview's forecast error: each replica's own generator, and each slot's standardised error now
        self._noise_rngs = [torch.Generator(device="cpu") for _ in range(self.replicas)]
        self._noise_z = torch.zeros(B, max(1, self._preview.numel()), device=device, dtype=dtype)
        self._weights = None
        if weights is not None:
            w = torch.as_tensor(weights, dtype=torch.float64).reshape(-1)
            if w.numel() != self.N or not bool((w >= 0).all()) or not float(w.sum()) > 0:
                raise DataError(f"weights: one non-negative weight per event ({self.N}), not all 0; got {w.numel()}")
            self._weights = w / w.sum()
        # human drivers behind every slot's car (``behind`` = (k, their IDMParams, b_max); physics/platoon.py)
        self._behind = None
        if behind is not None and int(behind[0]) > 0:
            k, self._driver, self._b_max = int(behind[0]), behind[1], float(behind[2])
            self._bv, self._bgap = (
                torch.zeros(B, k, device=device, dtype=dtype),
                torch.zeros(B, k, device=device, dtype=dtype),
            )
            self._behind = k
        # env.compile: the step's arithmetic under torch.compile (a new batch size: one more graph, then dynamic)
        self._advance_step = torch.compile(self._advance) if e.compile else self._advance
        self._make_specs(B)
        self.set_seed(seed)
        if record:
            self.reset_recorder()

    # ------------------------------------------------------------------ specs
    def _make_specs(self, B: int) -> None:
        f = dict(device=self.device, dtype=self._dtype)
        self.observation_spec = Composite(
            observation=Unbounded((B, self._obs_width), **f),
            state=Unbounded((B, self.OBS_DIM), **f),
            event=Unbounded((B,), device=self.device, dtype=torch.long),
            t=Unbounded((B,), device=self.device, dtype=torch.long),
            collision=Categorical(2, (B, 1), device=self.device, dtype=torch.bool),
            **{k: Unbounded((B, 1), **f) for k in ("accel",) + INDICATORS},
            shape=(B,),
        )
        self.action_spec = Bounded(low=self.a_min, high=self.a_max, shape=(B, self.ACTION_DIM), **f)
        self.reward_spec = Unbounded((B, 1), **f)
        self.done_spec = Composite(
            done=Categorical(2, (B, 1), device=self.device, dtype=torch.bool),
            terminated=Categorical(2, (B, 1), device=self.device, dtype=torch.bool),
            truncated=Categorical(2, (B, 1), device=self.device, dtype=torch.bool),
            shape=(B,),
        )

    def _set_seed(self, seed: int | None) -> None:
        seed = int(seed) if seed is not None else torch.seed()
        for g, n in zip(self._rngs, self._noise_rngs, strict=True):
            g.manual_seed(seed)
            n.manual_seed(seed + PREVIEW_NOISE_SEED)

    def set_replica_seeds(self, seeds) -> None:
        """One seed per replica: replica r's event draws come from its own generator, seeded ``seeds[r]``
        (one replica: the same as ``set_seed(seeds[0])``)."""
        if len(seeds) != self.replicas:
            raise ValueError(f"set_replica_seeds: {self.replicas} seeds expected, got {len(seeds)}")
        for g, n, s in zip(self._rngs, self._noise_rngs, seeds):
            g.manual_seed(int(s))
            n.manual_seed(int(s) + PREVIEW_NOISE_SEED)

    @property
    def obs_dim(self) -> int:
        """Width of ``observation`` (its spec's last dim): a network's input, ``+ action_dim`` a critic's."""
        return self.observation_spec["observation"].shape[-1]

    @property
    def action_dim(self) -> int:
        return self.action_spec.shape[-1]

    def rng_state(self, replica: int | None = None):
        """The state of the generators that draw the train-mode events (CPU byte tensors): a list, one per
        replica, or replica ``replica``'s."""
        return _states(self._rngs, replica)

    def set_rng_state(self, state, replica: int | None = None) -> None:
        """Restore ``rng_state()``: the following resets draw the same events as they did after it."""
        _restore(self._rngs, state, replica)

    def preview_noise_state(self, replica: int | None = None):
        """The state of the generators of the preview's forecast error (``env.preview_noise``; CPU byte
        tensors): a list, one per replica, or replica ``replica``'s; with ``rng_state()`` in a checkpoint,
        so that a resumed run draws the same errors."""
        return _states(self._noise_rngs, replica)

    def set_preview_noise_state(self, state, replica: int | None = None) -> None:
        """Restore ``preview_noise_state()``."""
        _restore(self._noise_rngs, state, replica)

    def _noise_draw(self, counts: list) -> torch.Tensor:
        """[sum(counts), K] standard normal draws for ``counts[r]`` slots of each replica r (replica-major, in
        slot order), each replica's from its own generator: a population member draws what its lone run draws."""
        K = self._noise_z.shape[1]
        z = [torch.randn((c, K), generator=g) for g, c in zip(self._noise_rngs, counts) if c]
        return torch.cat(z).to(self.device, self._dtype)

    _DYNAMIC = ("_ev", "_t", "_len", "_v", "_gap", "_rel", "_a_prev", "active")
    _DYNAMIC_BEHIND = ("_bv", "_bgap")  # with drivers behind

    def _dynamic_keys(self) -> tuple:
        noise = ("_noise_z",) if self._preview_std is not None else ()
        return self._DYNAMIC + (self._DYNAMIC_BEHIND if self._behind else ()) + noise

    def dynamic_state(self) -> dict:
        """The episodes in flight (each slot's event, step, state and last acceleration; the drivers behind)
        as plain tensors: with ``rng_state`` what a resumed training run needs to continue exactly."""
        return {
            **{k.lstrip("_"): getattr(self, k).clone() for k in self._dynamic_keys()},
            "next_event": self._next.tolist(),
        }

    def set_dynamic_state(self, s: dict) -> None:
        for k in self._dynamic_keys():
            if k == "_noise_z" and "noise_z" not in s:  # (rollouts saved before the error had a state)
                continue
            getattr(self, k).copy_(s[k.lstrip("_")])
        n = s["next_event"]
        self._next = torch.tensor([int(x) for x in n] if isinstance(n, (list, tuple)) else [int(n)], device=self.device)

    def replica_slots(self, r: int) -> slice:
        """The slots of replica ``r``."""
        return slice(r * self.per_replica, (r + 1) * self.per_replica)

    # ------------------------------------------------------------------ eval bookkeeping
    @property
    def all_done(self) -> bool:
        """Eval mode: every event has been driven to its end (or to a collision)."""
        return bool((self._next >= self.N).all()) and not bool(self.active.any())

    def reset_recorder(self) -> None:
        shape = (self.N * self.replicas, self.T)
        f = dict(device=self.device, dtype=self._dtype)
        self.recorded = {k: torch.zeros(shape, **f) for k in ("v", "gap", "rel", "accel", "accel_cmd", "reward")}
        if self.safety_filter:
            for k in ("shield_active", "emergency_brake"):
                self.recorded[k] = torch.zeros(shape, dtype=torch.bool, device=self.device)
        self.recorded["length"] = torch.zeros(self.N * self.replicas, dtype=torch.long, device=self.device)
        self._next.zero_()

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B = self.batch_size[0]
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(B)
        idx = torch.arange(B, device=self.device) if mask is None else mask.nonzero().squeeze(-1)
        k = idx.numel()
        if k:
            # the reset slots' replicas (idx is sorted, so replica-major) and, where a generator draws for them,
            # how many each replica has
            rep = self.replica_of[idx]
            counts = lambda: torch.bincount(rep, minlength=self.replicas).tolist()  # noqa: E731
            u = None
            if self.mode == "train":
                ev, u = self._draw(counts())
                act = torch.ones(k, dtype=torch.bool, device=self.device)
            else:
                if mask is None:  # a full reset starts a new pass over the events
                    self._next.zero_()
                    if self.record:
                        self.reset_recorder()
                # each replica's reset slots take its next events in slot order; past its last event a slot idles
                ev = self._next[rep] + torch.arange(k, device=self.device) - torch.searchsorted(rep, rep)
                act = ev < self.N
                ev = torch.where(act, ev, torch.zeros_like(ev))
                self._next = (self._next + torch.bincount(rep, minlength=self.replicas)).clamp_max(self.N)
            s = self.init_state[ev]
            a0 = self.init_accel[ev]
            if u is not None:
                s, a0 = self._far_start(s, a0, u)
            self._ev[idx], self._t[idx], self._len[idx] = ev, 0, self.length[ev]
            self._v[idx], self._gap[idx], self._rel[idx] = s[:, 0], s[:, 1], s[:, 2]
            self._a_prev[idx] = a0
            if self._behind:  # every driver at the car's speed and its model's equilibrium gap
                self._bv[idx] = s[:, :1].expand(-1, self._behind)
                self._bgap[idx] = equilibrium_gap(s[:, :1], self._driver).expand(-1, self._behind).to(self._dtype)
            self.active[idx] = act
            if self._preview_std is not None:  # a new episode's forecast error: from its stationary law
                self._noise_z[idx] = self._noise_draw(counts())
            if self.record and self.mode == "eval":
                e = self._row(ev, self.replica_of[idx])[act]
                for key, col in (("v", 0), ("gap", 1), ("rel", 2)):
                    self.recorded[key][e, 0] = s[act, col]
                self.recorded["length"][e] = 1
        zeros1 = torch.zeros(B, 1, device=self.device, dtype=self._dtype)
        false1 = torch.zeros(B, 1, device=self.device, dtype=torch.bool)
        state = torch.stack([self._v, self._gap, self._rel], -1)
        out = TensorDict(
            {
                "observation": self._observe(state, self._a_prev, self._ev, self._t, self._noise_z),
                "state": state,
                "event": self._ev.clone(),
                "t": self._t.clone(),
                "accel": zeros1.clone(),
                "fuel": zeros1,
                "jerk": zeros1.clone(),
                "ttc": ttc(self._gap, self._rel).unsqueeze(-1),
                "headway": time_headway(self._gap, self._v).unsqueeze(-1),
                "collision": false1,
                "done": false1.clone(),
                "terminated": false1.clone(),
                "truncated": false1.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )
        return out

    def _draw(self, counts: list) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Train mode: each replica's ``counts[r]`` new events (uniform, or a mixture's weights) and, with
        ``env.far_start_prob``, their far-start draws, from replica r's own generator (events first)."""
        far = self.cfg.far_start_prob > 0
        evs, us = [], []
        for g, c in zip(self._rngs, counts):
            if not c:
                continue
            if self._weights is None:
                evs.append(torch.randint(0, self.N, (c,), generator=g))
            else:  # a mixture: each event with its weight
                evs.append(torch.multinomial(self._weights, c, replacement=True, generator=g))
            if far:
                us.append(torch.rand(c, 3, generator=g))
        ev = torch.cat(evs).to(self.device)
        u = None if not far else torch.cat(us).to(self.device, self._dtype)
        return ev, u

    def _row(self, ev: torch.Tensor, replica: torch.Tensor) -> torch.Tensor:
        """The ``recorded`` row of event ``ev`` driven by ``replica``: in its replica's block."""
        return ev + replica * self.N

    def _far_start(self, s: torch.Tensor, a0: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``env.far_start_prob`` of the starts moved far behind: gap + U(0, far_start_gap), speed x U(0, 1),
        previous acceleration 0 (``u``: draws from the replica's own generator, so ``rng_state`` covers them)."""
        far = u[:, 0] < self.cfg.far_start_prob
        v = torch.where(far, s[:, 0] * u[:, 1], s[:, 0])
        gap = torch.where(far, s[:, 1] + self.cfg.far_start_gap * u[:, 2], s[:, 1])
        rel = s[:, 2] + (s[:, 0] - v)  # the same leader
        return torch.stack([v, gap, rel], -1), torch.where(far, torch.zeros_like(a0), a0)

    def _observe(self, state, a_prev, ev, t, noise_z) -> torch.Tensor:
        """``env.obs`` at each slot's step ``t`` (the base state alone: a copy of ``state``); ``noise_z``: each
        slot's standardised forecast error of the preview (``env.preview_noise``)."""
        if self._base_obs:
            return state.clone()
        return self._features(self.obs_spec, self._preview, state, a_prev, ev, t, self._preview_std, noise_z)

    def _features(self, spec: ObsSpec, steps, state, a_prev, ev, t, noise_std=None, noise_z=None) -> torch.Tensor:
        flat = ev[:, None] * self._T_t + (t[:, None] - self._lead_h).clamp_min(0)
        lead = self._v_lead_flat[flat]  # [B, H + 1]: v_lead[t - j]
        preview = lead_preview(self.v_lead, self.length, ev, t, steps) if steps.numel() else None
        if noise_std is not None:  # the forecast error of a V2V message (env.preview_noise): each slot's own
            preview = preview + noise_z * noise_std
        return observation(spec, state[:, 0], state[:, 1], state[:, 2], a_prev, lead, self.dt, preview)

    def _advance(self, a, v, gap, rel, a_prev, ev, t, length, bv, bgap, noise_z):
        """One step's arithmetic for every slot, a pure function of its inputs and the env's constants (the
        events, the reward, the drivers behind): ``(transition, t + 1, truncated, state, observation)``. The
        part ``env.compile`` compiles: no branch on a tensor's value, no Python state."""
        t1 = t + 1
        flat = ev * self._T_t + t1
        vl_next = self._v_lead_flat.index_select(0, flat)
        jump = None if self._jump_flat is None else self._jump_flat.index_select(0, flat)
        behind = (bv, bgap, self._driver, self._b_max) if self._behind else None
        step = transition(
            v,
            gap,
            rel,
            a,
            a_prev,
            vl_next,
            self.dt,
            self._v_floor,
            self.gap_update,
            self.fuel_a_min,
            self.fuel_a_max,
            self.p,
            jump,
            behind,
        )
        truncated = (t1 >= length - 1) & ~step.collision
        state = torch.stack([step.v, step.gap, step.rel], -1)
        return step, t1, truncated, state, self._observe(state, step.accel, ev, t1, noise_z)

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = tensordict.get("action").reshape(-1).to(self._dtype).clamp(self._a_lo, self.a_max)
        ev = self._ev
        if self._preview_std is not None:  # the forecast error one step on: AR(1), white when rho = 0
            z = self._noise_draw([self.per_replica] * self.replicas)  # every slot
            rho = self._noise_rho
            self._noise_z = rho * self._noise_z + math.sqrt(1.0 - rho * rho) * z if rho else z
        bv, bgap = (self._bv, self._bgap) if self._behind else (None, None)
        args = (a, self._v, self._gap, self._rel, self._a_prev, ev, self._t, self._len, bv, bgap, self._noise_z)
        step, t1, truncated, state, obs = self._advance_step(*args)
        v_n, gap_n, rel_n, a_real, collision, r = step.v, step.gap, step.rel, step.accel, step.collision, step.reward
        if step.behind is not None:
            self._bv, self._bgap = step.behind
        if self.record and self.mode == "eval":
            m = self.active
            e, tt = self._row(ev, self.replica_of)[m], t1[m]
            rec = self.recorded
            rec["accel"][e, tt - 1] = a_real[m]
            rec["accel_cmd"][e, tt - 1] = a[m]
            rec["reward"][e, tt - 1] = r[m]
            rec["v"][e, tt], rec["gap"][e, tt], rec["rel"][e, tt] = v_n[m], gap_n[m], rel_n[m]
            rec["length"][e] = tt + 1
            if self.safety_filter:
                if "shield_active" in tensordict.keys():
                    rec["shield_active"][e, tt - 1] = tensordict.get("shield_active").reshape(-1)[m]
                # emergency braking is what the car did: realised below a_min (the filter's flag is the command's)
                rec["emergency_brake"][e, tt - 1] = a_real[m] < self.a_min
        if self.mode == "eval":
            self.active = self.active & ~(truncated | collision)
        self._v, self._gap, self._rel, self._a_prev, self._t = v_n, gap_n, rel_n, a_real, t1
        out = TensorDict(
            {
                "observation": obs,
                "state": state,
                "event": ev.clone(),
                "t": t1,
                "accel": a_real.unsqueeze(-1),
                "fuel": step.fuel.unsqueeze(-1),
                "jerk": step.jerk.unsqueeze(-1),
                "ttc": step.ttc.unsqueeze(-1),
                "headway": step.headway.unsqueeze(-1),
                "collision": collision.unsqueeze(-1),
                "reward": r.unsqueeze(-1),
                "done": (collision | truncated).unsqueeze(-1),
                "terminated": collision.unsqueeze(-1),
                "truncated": truncated.unsqueeze(-1),
            },
            batch_size=self.batch_size,
            device=self.device,
        )
        return out
