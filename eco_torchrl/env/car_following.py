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
from .plan import tensor_plan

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
RING = 8  # train mode: each replica's ring of draws ahead holds this many batches of its slots
DRAW_WIDTH = 4  # a draw: the event (column 0) and the far start's three uniforms


class Slots(NamedTuple):
    """The episodes in flight, one row per slot ([B]; ``bv``, ``bgap``: [B, K] drivers behind, or None): the
    event and its step, the event's length, the state, the last realised acceleration, whether the slot drives
    an event (eval mode: False past the last one) and the preview's standardised forecast error [B, K]."""

    ev: torch.Tensor
    t: torch.Tensor
    length: torch.Tensor
    v: torch.Tensor
    gap: torch.Tensor
    rel: torch.Tensor
    a_prev: torch.Tensor
    active: torch.Tensor
    bv: torch.Tensor | None
    bgap: torch.Tensor | None
    noise_z: torch.Tensor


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


def _zero_at(x, rows: torch.Tensor):
    """``x`` (a tensor or a TensorDict, batch first) with the ``rows`` [B] zeroed, as TorchRL's partial reset pads
    an entry its reset does not return."""
    if isinstance(x, TensorDictBase):
        return x.apply(lambda y: _zero_at(y, rows))
    return torch.where(rows.view(-1, *([1] * (x.ndim - 1))), torch.zeros((), dtype=x.dtype, device=x.device), x)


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

    ``step_and_maybe_reset`` runs the step and the partial reset of the slots it ended as one pure function
    over fixed shapes (``_cycle``: ``_advance``, then ``_restart`` as masks), with no host sync and no merge
    of a reset's output: it returns exactly what TorchRL's own step-then-reset returns. ``env.compile=true``
    compiles those functions with torch.compile (one graph each, however many slots restart).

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

    # the state a step replaces: plain attributes, past nn.Module's and EnvBase's attribute bookkeeping (a few
    # microseconds each, a step's largest cost after its arithmetic at B = 1)
    _PER_STEP = frozenset({"_slots", "_head", "_taken", "_next", "_z_fresh", "_room"})

    def __setattr__(self, name, value):
        if name in CarFollowingEnv._PER_STEP:
            self.__dict__[name] = value
        else:
            super().__setattr__(name, value)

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
        self._rngs = [torch.Generator(device="cpu") for _ in range(self.replicas)]
        # the preview's forecast error: each replica's own generator
        self._noise_rngs = [torch.Generator(device="cpu") for _ in range(self.replicas)]
        self._cdf = None  # a training mixture's cumulative weights (None: every event equally likely)
        if weights is not None:
            w = torch.as_tensor(weights, dtype=torch.float64).reshape(-1)
            if w.numel() != self.N or not bool((w >= 0).all()) or not float(w.sum()) > 0:
                raise DataError(f"weights: one non-negative weight per event ({self.N}), not all 0; got {w.numel()}")
            self._cdf = (w / w.sum()).cumsum(0).to(device)
        # human drivers behind every slot's car (``behind`` = (k, their IDMParams, b_max); physics/platoon.py)
        self._behind = None
        if behind is not None and int(behind[0]) > 0:
            self._behind, self._driver, self._b_max = int(behind[0]), behind[1], float(behind[2])
        zeros = lambda *shape, dtype=dtype: torch.zeros(*shape, device=device, dtype=dtype)  # noqa: E731
        K = self._behind or 0
        self._slots = Slots(
            *(zeros(B, dtype=torch.long) for _ in range(3)),
            *(zeros(B) for _ in range(4)),
            torch.ones(B, dtype=torch.bool, device=device),
            zeros(B, K) if K else None,
            zeros(B, K) if K else None,
            zeros(B, max(1, self._preview.numel())),
        )
        self._z_fresh = None  # this step's innovations of the forecast error: a new episode's error (preview noise)
        self._next = torch.zeros(self.replicas, dtype=torch.long, device=device)  # eval mode: each replica's next event
        # train mode: each replica's ring of draws ahead (RING batches of its slots; ``_refill``, ``_restart``)
        Q = RING * self.per_replica
        width = DRAW_WIDTH if e.far_start_prob > 0 else 1  # (the event's column alone without far starts)
        self._draws = torch.zeros(self.replicas, Q, width, dtype=torch.float64, device=device)
        self._ring_base = (torch.arange(self.replicas, device=device) * Q)[:, None]  # each replica's first row
        self._head = torch.zeros(self.replicas, dtype=torch.long, device=device)  # the next draw to take
        self._taken = torch.full((self.replicas,), Q, dtype=torch.long, device=device)  # taken since the refill
        self._room = 0  # draws every replica surely has left (host-side: refilled when below one batch)
        # env.compile: the step and the restart under torch.compile (a new batch size: one more graph, then dynamic)
        compiled = torch.compile if e.compile else (lambda f: f)
        self._advance_step, self._restart_step, self._cycle_step = map(
            compiled, (self._advance, self._restart, self._cycle)
        )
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
        self.set_replica_seeds([seed] * self.replicas)

    def set_replica_seeds(self, seeds) -> None:
        """One seed per replica: replica r's event draws come from its own generator, seeded ``seeds[r]``
        (one replica: the same as ``set_seed(seeds[0])``)."""
        if len(seeds) != self.replicas:
            raise ValueError(f"set_replica_seeds: {self.replicas} seeds expected, got {len(seeds)}")
        for g, n, s in zip(self._rngs, self._noise_rngs, seeds):
            g.manual_seed(int(s))
            n.manual_seed(int(s) + PREVIEW_NOISE_SEED)
        self._empty_ring()

    @property
    def obs_dim(self) -> int:
        """Width of ``observation`` (its spec's last dim): a network's input, ``+ action_dim`` a critic's."""
        return self.observation_spec["observation"].shape[-1]

    @property
    def action_dim(self) -> int:
        return self.action_spec.shape[-1]

    # ------------------------------------------------------------------ the train-mode draws
    # Replica r's new episodes take the rows of one stream, rand(inf, DRAW_WIDTH) of its generator in order (the
    # event from column 0, the far start from 1-3); a ring of draws ahead is kept on the device, so a step takes
    # its draws with tensor ops and no host sync. Every row is drawn by a plain torch.rand, whose values do not
    # depend on how the stream is cut into calls: when the ring is refilled never changes what a slot gets.
    def _empty_ring(self) -> None:
        self._taken.fill_(self._draws.shape[1])
        self._head.zero_()
        self._room = 0

    def _refill(self) -> None:
        """Before a restart: refill each replica's ring where it may run short of one batch (host-side, every
        ``RING`` - 1 steps at most)."""
        if self.mode != "train" or self._room >= self.per_replica:
            return
        Q = self._draws.shape[1]
        for r, (g, n) in enumerate(zip(self._rngs, self._taken.tolist())):
            if n:  # the n rows taken since the last refill come after the ring's rows still ahead
                pos = (self._head[r] - n + torch.arange(n, device=self.device)) % Q
                rows = torch.rand(n, DRAW_WIDTH, generator=g, dtype=torch.float64)
                self._draws[r, pos] = rows[:, : self._draws.shape[2]].to(self.device)
        self._taken.zero_()
        self._room = Q

    def rng_state(self, replica: int | None = None):
        """The state of the train-mode event draws: per replica, its generator's state and the rows it drew
        ahead (``{"generator", "ahead"}``, CPU tensors): a list, one per replica, or replica ``replica``'s."""
        Q = self._draws.shape[1]

        def one(r):
            n = Q - int(self._taken[r])
            ahead = self._draws[r, (self._head[r] + torch.arange(n, device=self.device)) % Q]
            return {"generator": self._rngs[r].get_state(), "ahead": ahead.cpu()}

        return [one(r) for r in range(self.replicas)] if replica is None else one(replica)

    def set_rng_state(self, state, replica: int | None = None) -> None:
        """Restore ``rng_state()``: the following resets draw the same events as they did after it (a bare
        generator state, as checkpoints before the ring hold it, restores the generator alone)."""
        states = [(replica, state)] if replica is not None else list(enumerate(state))
        Q = self._draws.shape[1]
        for r, st in states:
            gen, ahead = (st["generator"], st["ahead"]) if isinstance(st, dict) else (st, self._draws[r, :0])
            if ahead.shape[0] > Q:
                raise ValueError(f"set_rng_state: {ahead.shape[0]} draws ahead, more than this env's ring holds ({Q})")
            self._rngs[r].set_state(gen)
            self._draws[r, : ahead.shape[0]] = ahead.to(self.device)
            self._head[r], self._taken[r] = 0, Q - ahead.shape[0]
        self._room = Q - int(self._taken.max())

    def preview_noise_state(self, replica: int | None = None):
        """The state of the generators of the preview's forecast error (``env.preview_noise``; CPU byte
        tensors): a list, one per replica, or replica ``replica``'s; with ``rng_state()`` in a checkpoint,
        so that a resumed run draws the same errors."""
        return _states(self._noise_rngs, replica)

    def set_preview_noise_state(self, state, replica: int | None = None) -> None:
        """Restore ``preview_noise_state()``."""
        _restore(self._noise_rngs, state, replica)

    def _noise_draw(self) -> torch.Tensor | None:
        """[B, K] standard normal draws, each replica's from its own generator (a population member draws what
        its lone run draws); None without a preview noise."""
        if self._preview_std is None:
            return None
        K = self._slots.noise_z.shape[1]
        z = [torch.randn((self.per_replica, K), generator=g) for g in self._noise_rngs]
        return torch.cat(z).to(self.device, self._dtype)

    _SAVED = {"length": "len"}  # the names the slots' fields were saved under

    def dynamic_state(self) -> dict:
        """The episodes in flight (each slot's event, step, state and last acceleration; the drivers behind)
        as plain tensors: with ``rng_state`` what a resumed training run needs to continue exactly."""
        return {
            **{self._SAVED.get(k, k): v.clone() for k, v in self._slots._asdict().items() if v is not None},
            "next_event": self._next.tolist(),
        }

    def set_dynamic_state(self, s: dict) -> None:
        saved = {k: self._SAVED.get(k, k) for k in Slots._fields}  # (noise_z: absent from rollouts before it)
        self._slots = Slots(
            **{k: s[saved[k]].to(v) if v is not None and saved[k] in s else v for k, v in self._slots._asdict().items()}
        )
        n = s["next_event"]
        self._next = torch.tensor([int(x) for x in n] if isinstance(n, (list, tuple)) else [int(n)], device=self.device)

    def replica_slots(self, r: int) -> slice:
        """The slots of replica ``r``."""
        return slice(r * self.per_replica, (r + 1) * self.per_replica)

    # ------------------------------------------------------------------ eval bookkeeping
    @property
    def active(self) -> torch.Tensor:
        """[B] bool: which slots drive an event (eval mode: False for a slot past the last event)."""
        return self._slots.active

    @property
    def all_done(self) -> bool:
        """Eval mode: every event has been driven to its end (or to a collision)."""
        return bool((self._next >= self.N).all()) and not bool(self._slots.active.any())

    def reset_recorder(self) -> None:
        """Empty trajectories; ``recorded`` holds them ([rows, T]; a last row takes the writes of idle slots).
        Stored time-major ([T, rows]) and read through a transposed view: the slots of an evaluation step
        together, so that a step's writes land side by side, not one cache line per slot (a ``recorded``
        entry is not contiguous: ``env_trajectories`` copies it out)."""
        shape = (self.T, self.N * self.replicas + 1)
        f = dict(device=self.device, dtype=self._dtype)
        keys = ("v", "gap", "rel", "accel", "accel_cmd", "reward")
        self._rec = {k: torch.zeros(shape, **f) for k in keys}
        if self.safety_filter:
            for k in ("shield_active", "emergency_brake"):
                self._rec[k] = torch.zeros(shape, dtype=torch.bool, device=self.device)
        self._rec["length"] = torch.zeros(shape[1], dtype=torch.long, device=self.device)
        self.recorded = {k: v[:-1] if v.ndim == 1 else v[:, :-1].T for k, v in self._rec.items()}
        self._next.zero_()

    def _rows(self, ev: torch.Tensor, where: torch.Tensor) -> torch.Tensor:
        """The ``recorded`` row of each slot's event (in its replica's block), the idle row where not ``where``."""
        return torch.where(where, ev + self.replica_of * self.N, self.N * self.replicas)

    def _record_step(self, s: Slots, a, step: Transition, shield) -> None:
        """Eval mode: write one step of every driving slot (``s``: the slots before the step) at fixed shapes."""
        rec, e, t1 = self._rec, self._rows(s.ev, s.active), s.t + 1
        for key, col, val in (
            ("accel", s.t, step.accel),
            ("accel_cmd", s.t, a),
            ("reward", s.t, step.reward),
            ("v", t1, step.v),
            ("gap", t1, step.gap),
            ("rel", t1, step.rel),
        ):
            rec[key].index_put_((col, e), val)
        rec["length"].index_put_((e,), t1 + 1)
        if self.safety_filter:
            if shield is not None:
                rec["shield_active"].index_put_((s.t, e), shield.reshape(-1))
            # emergency braking is what the car did: realised below a_min (the filter's flag is the command's)
            rec["emergency_brake"].index_put_((s.t, e), step.accel < self.a_min)

    def _record_start(self, s: Slots, started: torch.Tensor) -> None:
        """Eval mode: the first state of every slot that ``started`` an event."""
        e, t0 = self._rows(s.ev, started), torch.zeros_like(s.t)
        for key, val in (("v", s.v), ("gap", s.gap), ("rel", s.rel)):
            self._rec[key].index_put_((t0, e), val)
        self._rec["length"].index_put_((e,), torch.ones_like(s.t))

    # ------------------------------------------------------------------ the pure step and restart
    def _event_of(self, u: torch.Tensor) -> torch.Tensor:
        """The events of uniform draws ``u`` (float64): uniformly, or by a mixture's weights (inverse CDF)."""
        if self._cdf is None:
            return (u * self.N).long().clamp_max(self.N - 1)
        return torch.searchsorted(self._cdf, u, right=True).clamp_max(self.N - 1)

    def _far_start(self, s: torch.Tensor, a0: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``env.far_start_prob`` of the starts moved far behind: gap + U(0, far_start_gap), speed x U(0, 1),
        previous acceleration 0 (``u``: draws from the replica's own generator, so ``rng_state`` covers them)."""
        far = u[:, 0] < self.cfg.far_start_prob
        v = torch.where(far, s[:, 0] * u[:, 1], s[:, 0])
        gap = torch.where(far, s[:, 1] + self.cfg.far_start_gap * u[:, 2], s[:, 1])
        rel = s[:, 2] + (s[:, 0] - v)  # the same leader
        return torch.stack([v, gap, rel], -1), torch.where(far, torch.zeros_like(a0), a0)

    def _restart(self, mask, s: Slots, head, taken, nxt, draws, z_new):
        """The slots of ``mask`` [B] start their next episode, the others go on: ``(slots, head, taken, nxt,
        started)``, a pure function with fixed shapes and no branch on a tensor's value (compiled under
        ``env.compile``). Train mode: replica r's k-th slot in ``mask`` takes the k-th row ahead in its ring of
        draws (``draws`` [R, Q, DRAW_WIDTH], ``head`` [R] the next row, ``taken`` [R] the rows taken since the
        refill); eval mode: each replica's next events in slot order (``nxt`` [R]), a slot past the last one
        idles. ``z_new`` [B, K]: the new episodes' forecast errors (or None). ``started``: the slots that began
        an event."""
        R, P = self.replicas, self.per_replica
        m = mask.view(R, P)
        rank, count = (m.cumsum(1) - 1).clamp_min(0), m.sum(1)
        if self.mode == "train":
            Q = draws.shape[1]
            pos = head[:, None] + rank  # < 2Q: the ring's row, wrapped once at most
            pos = torch.where(pos >= Q, pos - Q, pos) + self._ring_base
            u = draws.reshape(R * Q, -1).index_select(0, pos.reshape(-1))
            ev, act = self._event_of(u[:, 0]), torch.ones_like(mask)
            head = head + count
            head, taken = torch.where(head >= Q, head - Q, head), taken + count
        else:
            ev = (nxt[:, None] + rank).reshape(-1)
            act = ev < self.N
            ev = torch.where(act, ev, torch.zeros_like(ev))
            nxt = (nxt + count).clamp_max(self.N)
        st, a0 = self.init_state.index_select(0, ev), self.init_accel.index_select(0, ev)
        if self.mode == "train" and self.cfg.far_start_prob > 0:
            st, a0 = self._far_start(st, a0, u[:, 1:].to(self._dtype))

        def pick(new, old):
            return torch.where(mask.view(-1, *([1] * (old.ndim - 1))), new, old)

        bv, bgap = s.bv, s.bgap
        if self._behind:  # every driver at the car's speed and its model's equilibrium gap
            k = self._behind
            bv = pick(st[:, :1].expand(-1, k), bv)
            bgap = pick(equilibrium_gap(st[:, :1], self._driver).expand(-1, k).to(self._dtype), bgap)
        new = Slots(
            pick(ev, s.ev),
            pick(torch.zeros_like(s.t), s.t),
            pick(self.length.index_select(0, ev), s.length),
            pick(st[:, 0], s.v),
            pick(st[:, 1], s.gap),
            pick(st[:, 2], s.rel),
            pick(a0, s.a_prev),
            pick(act, s.active),
            bv,
            bgap,
            s.noise_z if z_new is None else pick(z_new, s.noise_z),
        )
        return new, head, taken, nxt, mask & act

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

    def _advance(self, a, s: Slots):
        """One step's arithmetic for every slot, a pure function of the slots and the env's constants (the
        events, the reward, the drivers behind): ``(transition, truncated, slots after, state, observation)``.
        Compiled under ``env.compile``: no branch on a tensor's value, no Python state."""
        t1 = s.t + 1
        flat = s.ev * self._T_t + t1
        vl_next = self._v_lead_flat.index_select(0, flat)
        jump = None if self._jump_flat is None else self._jump_flat.index_select(0, flat)
        behind = (s.bv, s.bgap, self._driver, self._b_max) if self._behind else None
        step = transition(
            s.v,
            s.gap,
            s.rel,
            a,
            s.a_prev,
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
        truncated = (t1 >= s.length - 1) & ~step.collision
        active = s.active & ~(truncated | step.collision) if self.mode == "eval" else s.active
        bv, bgap = step.behind if step.behind is not None else (s.bv, s.bgap)
        after = s._replace(
            t=t1, v=step.v, gap=step.gap, rel=step.rel, a_prev=step.accel, active=active, bv=bv, bgap=bgap
        )
        state = torch.stack([step.v, step.gap, step.rel], -1)
        return step, truncated, after, state, self._observe(state, step.accel, s.ev, t1, s.noise_z)

    def _cycle(self, a, s: Slots, head, taken, nxt, draws, z_new):
        """A step and the restart of every slot it ended, in one pure function (``_advance`` then ``_restart``;
        compiled as one graph under ``env.compile``): the transition, the ``next`` entries, the restart's
        results, the dones and the next step's input (TorchRL's partial reset merged, as masks)."""
        step, truncated, after, state, obs = self._advance(a, s)
        done = step.collision | truncated
        if torch.compiler.is_compiling() or bool(done.any()):
            new, head, taken, nxt, started = self._restart(done, after, head, taken, nxt, draws, z_new)
        else:  # (eager, no slot ended: the restart would change nothing; skipping it saves its ops)
            new, started = after, done
        zero = torch.zeros_like(step.accel)
        root = self._input_values(
            new, *(torch.where(done, zero, x) for x in (step.accel, step.fuel, step.jerk))
        )  # (a restarted slot's: as its reset gives them)
        return step, self._next_values(step, truncated, state, obs, s), new, head, taken, nxt, started, done, root

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B = self.batch_size[0]
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(B)
        if mask is None:  # a full reset: every slot starts anew (eval mode: a new pass over the events)
            mask = torch.ones(B, dtype=torch.bool, device=self.device)
            self._z_fresh = self._noise_draw()
            if self.mode == "eval":
                self._next.zero_()
                if self.record:
                    self.reset_recorder()
        started = self._restart_slots(mask, self._z_fresh)
        s = self._slots
        if self.record and self.mode == "eval":
            self._record_start(s, started)
        zeros = (torch.zeros_like(s.v) for _ in range(3))  # (three tensors: TorchRL's merge writes into them)
        return TensorDict._new_unsafe(self._input_values(s, *zeros), batch_size=self.batch_size, device=self.device)

    INPUT_KEYS = (
        "observation",
        "state",
        "event",
        "t",
        "accel",
        "fuel",
        "jerk",
        "ttc",
        "headway",
        "collision",
        "done",
        "terminated",
        "truncated",
    )  # the entries of a step's input (``_input_values``), in order

    def _input_values(self, s: Slots, accel, fuel, jerk, keys=INPUT_KEYS, state=None, obs=None) -> dict:
        """The entries of a step's input at the slots ``s`` (what a reset returns, and what a step that restarts
        its ended slots passes on): ``accel``, ``fuel``, ``jerk`` [B] of the last step (0 after a reset).
        ``keys``: only these entries (of ``INPUT_KEYS``; the others are not computed); ``state``, ``obs``: the
        slots' state and observation, already computed (as ``_advance`` computes them for slots that go on)."""
        if state is None and ("state" in keys or "observation" in keys):
            state = torch.stack([s.v, s.gap, s.rel], -1)
        false1 = torch.zeros_like(s.active).unsqueeze(-1) if "collision" in keys or "done" in keys else None
        make = {
            "observation": lambda: obs if obs is not None else self._observe(state, s.a_prev, s.ev, s.t, s.noise_z),
            "state": lambda: state,
            "event": lambda: s.ev.clone(),
            "t": lambda: s.t.clone(),
            "accel": lambda: accel.unsqueeze(-1),
            "fuel": lambda: fuel.unsqueeze(-1),
            "jerk": lambda: jerk.unsqueeze(-1),
            "ttc": lambda: ttc(s.gap, s.rel).unsqueeze(-1),
            "headway": lambda: time_headway(s.gap, s.v).unsqueeze(-1),
            "collision": lambda: false1,
            "done": lambda: false1.clone(),
            "terminated": lambda: torch.zeros_like(s.active).unsqueeze(-1),
            "truncated": lambda: torch.zeros_like(s.active).unsqueeze(-1),
        }
        return {k: make[k]() for k in keys}

    def _restart_slots(self, mask: torch.Tensor, z_new) -> torch.Tensor:
        """Restart the slots of ``mask`` (``_restart``), its draws refilled first; the slots that started."""
        self._refill()
        self._slots, self._head, self._taken, self._next, started = self._restart_step(
            mask, self._slots, self._head, self._taken, self._next, self._draws, z_new
        )
        self._room -= self.per_replica
        return started

    def _step_noise(self) -> None:
        """The forecast error one step on (AR(1), white when rho = 0); this step's innovations are a new
        episode's error."""
        z = self._noise_draw()
        if z is None:
            return
        rho = self._noise_rho
        nz = rho * self._slots.noise_z + math.sqrt(1.0 - rho * rho) * z if rho else z
        self._slots, self._z_fresh = self._slots._replace(noise_z=nz), z

    def _action(self, tensordict: TensorDictBase) -> torch.Tensor:
        return tensordict.get("action").reshape(-1).to(self._dtype).clamp(self._a_lo, self.a_max)

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = self._action(tensordict)
        self._step_noise()
        s = self._slots
        step, truncated, self._slots, state, obs = self._advance_step(a, s)
        if self.record and self.mode == "eval":
            self._record_step(s, a, step, tensordict.get("shield_active", None))
        return TensorDict._new_unsafe(
            self._next_values(step, truncated, state, obs, s), batch_size=self.batch_size, device=self.device
        )

    @staticmethod
    def _next_values(step: Transition, truncated, state, obs, s: Slots) -> dict:
        """The ``next`` entries of a step from the slots ``s``."""
        return {
            "observation": obs,
            "state": state,
            "event": s.ev.clone(),
            "t": s.t + 1,
            "accel": step.accel.unsqueeze(-1),
            "fuel": step.fuel.unsqueeze(-1),
            "jerk": step.jerk.unsqueeze(-1),
            "ttc": step.ttc.unsqueeze(-1),
            "headway": step.headway.unsqueeze(-1),
            "collision": step.collision.unsqueeze(-1),
            "reward": step.reward.unsqueeze(-1),
            "done": (step.collision | truncated).unsqueeze(-1),
            "terminated": step.collision.unsqueeze(-1),
            "truncated": truncated.unsqueeze(-1),
        }

    def inputs_of(self, policy) -> tuple | None:
        """The step's input entries (of ``INPUT_KEYS``) ``policy`` reads (``policy.in_keys``; all without
        one); None when it reads another one (an entry of its own from the step before): ``drive`` cannot
        drive it."""
        wanted = getattr(policy, "in_keys", None)
        if wanted is None:
            return self.INPUT_KEYS
        wanted = set(wanted)
        keys = tuple(k for k in self.INPUT_KEYS if k in wanted)
        return keys if len(keys) == len(wanted) else None

    @torch.no_grad()
    def drive(self, policy, max_steps: int) -> bool:
        """Eval mode with ``record``: a full reset, then ``policy`` (a TensorDict module from the step's input
        entries to ``action``, maybe behind the safety filter, which adds ``shield_active``) drives every event
        to its end in at most ``max_steps`` steps; whether it finished (the trajectories: ``recorded``). The
        same steps, restarts and records as a loop of ``policy`` and ``step_and_maybe_reset`` (``_cycle``),
        without what no one reads: the step's ``next`` entries, the input entries the policy does not read
        (``policy.in_keys``: all of them without one), TorchRL's per-step bookkeeping; a policy with a plan
        (``env.plan.tensor_plan``) runs as its plan, over a dict of those entries."""
        if self.mode != "eval" or not self.record:
            raise ValueError("CarFollowingEnv.drive: an eval-mode env with record=True")
        keys = self.inputs_of(policy)
        if keys is None:
            raise ValueError(f"CarFollowingEnv.drive: the policy reads more than {self.INPUT_KEYS}")
        B, dev = self.batch_size, self.device
        plan = tensor_plan(policy)  # (None: the policy runs as the TensorDict module it is)
        td = self.reset().select(*keys)
        td = {k: td.get(k) for k in keys} if plan is not None else td
        for _ in range(max_steps):
            if self.all_done:
                return True
            if plan is not None:
                plan(td)
            else:
                td = policy(td)
            a = self._action(td)
            self._step_noise()
            s = self._slots
            step, truncated, after, state, obs = self._advance_step(a, s)
            done = step.collision | truncated
            self._record_step(s, a, step, td.get("shield_active", None))
            zero = None
            if bool(done.any()):  # (as _cycle: the restart of the slots the step ended)
                after, self._head, self._taken, self._next, started = self._restart_step(
                    done, after, self._head, self._taken, self._next, self._draws, self._z_fresh
                )
                self._record_start(after, started)
                state = obs = None
                zero = torch.zeros_like(step.accel)
            self._slots = after
            values = (
                (step.accel, step.fuel, step.jerk)
                if zero is None
                else (torch.where(done, zero, x) for x in (step.accel, step.fuel, step.jerk))
            )
            td = self._input_values(after, *values, keys=keys, state=state, obs=obs)
            if plan is None:
                td = TensorDict._new_unsafe(td, batch_size=B, device=dev)
        return self.all_done

    def _step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """TorchRL's ``step_and_maybe_reset``, its partial reset as masks in the same pure function as the step
        (``_cycle``): no host sync, no merge of a reset's output, the same data as TorchRL's own path."""
        if tensordict.device != self.device:
            tensordict = tensordict.to(self.device)
        a = self._action(tensordict)
        self._step_noise()
        self._refill()
        s = self._slots
        step, nxt, new, self._head, self._taken, self._next, started, done, root = self._cycle_step(
            a, s, self._head, self._taken, self._next, self._draws, self._z_fresh
        )
        self._room -= self.per_replica
        self._slots = new
        if self.record and self.mode == "eval":
            self._record_step(s, a, step, tensordict.get("shield_active", None))
            self._record_start(new, started)
        tensordict.set("next", TensorDict._new_unsafe(nxt, batch_size=self.batch_size, device=self.device))
        kept = {k: _zero_at(v, done) for k, v in tensordict.items() if k != "next" and k not in nxt}
        return tensordict, TensorDict._new_unsafe({**kept, **root}, batch_size=self.batch_size, device=self.device)
