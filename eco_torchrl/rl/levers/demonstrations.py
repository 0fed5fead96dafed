"""Learning from the oracle: its plans on the training events as (observation, action) demonstrations.

The oracle (``control/oracle``, ``python -m eco_torchrl.oracle split=train``) plans each training event
with the leader's whole future known. Its plan, replayed through the env, gives at every step the
observation the actor would have seen there (``physics.observation``, the gap range and the
normalisation of the training env) and the oracle's command: the pairs that

- ``agent.bc_pretrain_steps`` clone into the actor before reinforcement learning starts
  (behaviour-cloning pretraining), and
- ``agent.bc_weight`` keeps in the actor's loss as a TD3+BC-style term, bc_weight x the mean squared
  difference between the actor's action and the oracle's on a batch of demonstrations, decaying linearly
  to 0 over ``agent.bc_anneal_frac`` of the frame budget;

and, as whole transitions (``oracle_transitions``: observation, command, the env's reward for each member's
reward weights, next observation, done flags), the demonstrations that
``agent.demo_fraction`` mixes into every member's replay batch (DDPGfD-style: that share of each batch drawn
from the oracle's transitions instead of the member's own, decaying linearly to 0 over
``agent.demo_anneal_frac`` of the frame budget; ``mix_demonstrations``).

Only training data is ever read: an oracle file must be for exactly this run's training events (their names,
count and lengths) and for the same env settings (``check_matches``), else ``DemonstrationError``. (The
relabelled states of a policy, DAgger-style, and stress scenarios at a training seed were further sources
until 0.4.0; both lowered or left the test saving, docs/preview.md, and were retired.) An event whose plan did not converge gives no
demonstration (it may break a rule: collide, end behind); the count is reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from ...control.oracle import trajectories as tj
from ...data import EventSet
from ...params import EcoError
from ...physics.observation import ObsSpec, trajectory_observation
from ..builders import observe
from . import Lever, Run


class DemonstrationError(EcoError, ValueError):
    """An oracle file that is not this run's training events' (the message says what differs)."""


@dataclass
class Demonstrations:
    """The oracle's pairs: ``obs`` [M, d] (as the actor sees them: gap range and normalisation applied),
    ``action`` [M, 1] (its commands), from ``events`` training events (or sub-events of them)."""

    obs: torch.Tensor
    action: torch.Tensor
    events: int
    left_out: int = 0  # events whose plan did not converge (no demonstration)

    def __len__(self) -> int:
        return self.obs.shape[0]

    def to(self, device) -> "Demonstrations":
        return Demonstrations(self.obs.to(device), self.action.to(device), self.events, self.left_out)

    def sample(self, gens: list, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """[P, n, d] observations and [P, n, 1] actions, member p's ``n`` drawn from its generator ``gens[p]``."""
        idx = torch.stack([torch.randint(0, len(self), (n,), generator=g) for g in gens]).to(self.obs.device)
        return self.obs[idx], self.action[idx]


def _plan(path, train: EventSet, env_cfg) -> tuple[torch.Tensor, EventSet, int]:
    """(the converged plans [n, T] of the oracle file ``path`` (a run dir or its ``oracle_trajectories.pt``),
    the events they were solved on, the count of plans left out: not converged), checked to be the
    car-alone oracle of exactly the training events ``train`` under ``env_cfg``."""
    where = f"agent.demo_oracle={path}: "
    try:
        d = tj.load(path)
        if d["origin"] is not None:
            raise tj.OracleFileError(
                f"{where}solved from a policy's states or on stress scenarios, demonstrations retired in 0.4.0"
            )
        tj.check_matches(d, train, env_cfg, where)
        es = train
    except tj.OracleFileError as e:
        raise DemonstrationError(
            f"{e} (demonstrations come from the training events only: solve them with "
            "python -m eco_torchrl.oracle split=train and the run's data settings)"
        ) from None
    if d.get("string") is not None:
        raise DemonstrationError(f"{where}a string's oracle; the car-alone oracle is needed")
    ok = d["converged"].bool()
    if bool(ok.all()):
        return d["accel"], es, 0
    keep = ok.nonzero().flatten()  # a plan the solver did not finish may break a rule (collide): no demonstration
    if keep.numel() == 0:
        raise DemonstrationError(f"{where}no plan in it converged")
    return d["accel"][keep], es.subset(keep.tolist()), int((~ok).sum())


def _observations(spec: ObsSpec, traj: dict, train: EventSet, env_cfg) -> torch.Tensor:
    """[N, T, width] the raw observation of ``spec`` at every state of the replayed trajectories."""
    dt = float(env_cfg.dt)
    a0 = train.initial_accel(dt)
    return trajectory_observation(
        spec, traj["v"], traj["gap"], traj["rel"], traj["accel"], a0, train.td["v_lead"], dt, train.length
    ).float()


def _command_steps(traj: dict, T: int) -> torch.Tensor:
    """[N, T] the steps t = 0..L-2 that carry a command."""
    return torch.arange(T)[None, :] < (traj["length"].long() - 1)[:, None]


def _normalised(x: torch.Tensor, loc, scale) -> torch.Tensor:
    return x if loc is None else (x - loc) / scale


def oracle_demonstrations(path, train: EventSet, env_cfg, observe, loc=None, scale=None) -> Demonstrations:
    """The pairs of the oracle run ``path`` (a run dir or its ``oracle_trajectories.pt``) on the training
    events ``train``: its plan replayed through the env (``env_cfg``: the run's), the observation of
    ``env.obs`` at every step that has a command, through ``observe`` (the gap range) and the normalisation
    (``loc``, ``scale``; None: none)."""
    accel, es, left_out = _plan(path, train, env_cfg)
    traj = tj.replay(es, accel, env_cfg)
    obs = _observations(ObsSpec.of(env_cfg), traj, es, env_cfg)
    T = obs.shape[1]
    acts = _command_steps(traj, T)
    plan = accel[:, :T].float().clamp(float(env_cfg.a_min), float(env_cfg.a_max))
    if plan.shape[1] < T:
        plan = torch.cat([plan, plan.new_zeros(plan.shape[0], T - plan.shape[1])], 1)
    x = _normalised(observe(obs[acts]), loc, scale)
    return Demonstrations(x, plan[acts].unsqueeze(-1), len(es), left_out)


def oracle_transitions(path, train: EventSet, env_cfg, rewards: list, observe, loc=None, scale=None) -> TensorDict:
    """The oracle's plan on the training events as replay transitions, [P, M] for the P members' reward
    configs ``rewards`` (each member's rewards are the env's for its own weights; the rest is shared):
    ``observation`` and ``("next", "observation")`` as the actor sees them (``observe``, ``loc``/``scale``),
    ``action`` the command the env applied, ``("next", "reward")``, ``done``/``terminated``/``truncated``
    as the env flags them (an event's last command truncates it; a collision, which the oracle's gap rule
    excludes, would terminate it)."""
    accel, train, _ = _plan(path, train, env_cfg)
    by_reward: dict[str, dict] = {}
    for r in rewards:  # one replay per distinct reward config (the trajectory is the same; the rewards differ)
        by_reward.setdefault(repr(r), tj.replay(train, accel, env_cfg, r))
    traj = next(iter(by_reward.values()))
    obs = _observations(ObsSpec.of(env_cfg), traj, train, env_cfg)
    T = obs.shape[1]
    acts = _command_steps(traj, T)
    nxt = torch.cat([torch.zeros_like(acts[:, :1]), acts[:, :-1]], 1)  # the state after each command: t + 1
    L = traj["length"].long()
    last = torch.arange(T)[None, :] == (L - 2)[:, None]
    collided = torch.cat([traj["gap"][:, 1:] < 0, torch.zeros_like(acts[:, :1])], 1)
    out = {
        "observation": _normalised(observe(obs[acts]), loc, scale),
        "action": traj["accel_cmd"][acts].float().unsqueeze(-1),
        ("next", "observation"): _normalised(observe(obs[nxt]), loc, scale),
        ("next", "terminated"): collided[acts].unsqueeze(-1),
        ("next", "truncated"): (last & ~collided)[acts].unsqueeze(-1),
    }
    out[("next", "done")] = out[("next", "terminated")] | out[("next", "truncated")]
    M, P = int(acts.sum()), len(rewards)
    td = TensorDict({k: v.expand(P, *v.shape) for k, v in out.items()}, [P, M])
    td.set(
        ("next", "reward"),
        torch.stack([by_reward[repr(r)]["reward"][acts].float() for r in rewards]).unsqueeze(-1),
    )
    return td


def demo_fraction(frac: float, fraction: float, anneal_frac: float) -> float:
    """The share of a replay batch drawn from the demonstrations at ``frac`` of the frame budget."""
    return float(fraction) * bc_factor(frac, anneal_frac)


def mix_demonstrations(sample: TensorDict, demos: TensorDict, gens: list, fraction: float) -> TensorDict:
    """A member's replay batch with its last round(``fraction`` x n) transitions replaced by demonstrations
    of its own draw (``gens[p]``): ``sample`` [P, ..., n] (the replay keys), ``demos`` [P, M]."""
    n = sample.shape[-1]
    k = int(round(float(fraction) * n))
    if k <= 0:
        return sample
    lead = sample.shape[1:-1]
    M = demos.shape[1]
    idx = torch.stack([torch.randint(0, M, (*lead, k), generator=g) for g in gens]).to(demos.device)
    p = torch.arange(len(gens), device=demos.device).reshape(-1, *([1] * (idx.dim() - 1))).expand_as(idx)
    own = sample[..., : n - k].select(*demos.keys(True, True))
    return torch.cat([own, demos[p, idx]], -1)


def bc_loss(actor, demos: Demonstrations, gens: list, n: int) -> torch.Tensor:
    """[P] each member's mean squared difference between its action and the oracle's on ``n`` demonstrations
    of its own draw (``actor``: the stacked deterministic actor, input [P, n, d])."""
    obs, act = demos.sample(gens, n)
    out = actor(TensorDict({"observation": obs}, list(obs.shape[:-1]))).get("action")
    return (out - act).pow(2).mean(dim=(-2, -1))


def bc_term(agent, obs: torch.Tensor, act: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """[P] the TD3+BC-style term of the actor loss (an extra term of the update, ``update.Update``): ``weight``
    x each member's mean squared difference between its action and the oracle's on demonstrations [P, n, d]
    drawn from its own stream (``Demonstrations.sample``)."""
    out = agent.actor(TensorDict({"observation": obs}, list(obs.shape[:-1]))).get("action")
    return weight * (out - act).pow(2).mean(dim=(-2, -1))


def bc_factor(frac: float, anneal_frac: float) -> float:
    """The BC term's weight factor at ``frac`` of the frame budget: 1 - frac / anneal_frac, down to 0."""
    if anneal_frac <= 0:
        return 0.0
    return max(0.0, 1.0 - float(frac) / float(anneal_frac))


def pretrain_actor(actor, demos: Demonstrations, gens: list, steps: int, batch: int, lr: float, log=print) -> list:
    """``steps`` behaviour-cloning steps of every member's actor on the demonstrations (its own Adam);
    returns each member's loss at the last step."""
    params = [p for p in actor.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=lr)
    loss = None
    for i in range(int(steps)):
        loss = bc_loss(actor, demos, gens, batch)
        opt.zero_grad(set_to_none=True)
        loss.sum().backward()  # each member's own mean: its own gradient
        opt.step()
        if log is not None and (i + 1) % max(1, int(steps) // 4) == 0:
            log(f"[eco_torchrl] BC pretraining: step {i + 1}/{steps}, loss {[round(x, 4) for x in loss.tolist()]}")
    return [] if loss is None else loss.detach().tolist()


# ---------------------------------------------------------------- the lever
class DemonstrationsLever(Lever):
    """Learning from the oracle's plans on the training events (``agent.demo_oracle``): BC pretraining before the first batch (``agent.bc_pretrain_steps``), the
    TD3+BC term of the actor loss (``agent.bc_weight``) and the replay's demonstrations
    (``agent.demo_fraction``), each annealed over its share of the frame budget."""

    name = "demonstrations"

    def __init__(self, run: Run):
        a, env_cfg, train = run.cfg.agent, run.cfg.env, run.splits.train
        self.cfg, self.agent = a, run.agent
        norm = (run.loc, run.scale) if a.obs_norm else (None, None)
        gap_max = float(a.obs_gap_max)
        self.demos = oracle_demonstrations(a.demo_oracle, train, env_cfg, lambda x: observe(x, gap_max), *norm)
        self.demos = self.demos.to(run.device)
        print(
            f"[eco_torchrl] demonstrations: {len(self.demos):,} oracle steps of {self.demos.events} events "
            f"({self.demos.left_out} plans left out: not converged)"
        )
        self.transitions = None  # the same plans as whole transitions, for the replay batches
        if a.demo_fraction > 0:
            self.transitions = oracle_transitions(
                a.demo_oracle, train, env_cfg, run.rewards, lambda x: observe(x, gap_max), *norm
            ).to(run.device)

    def share(self, fraction: float) -> float:
        """The demonstrations' share of a replay batch at ``fraction`` of the frame budget."""
        if self.transitions is None:
            return 0.0
        return demo_fraction(fraction, self.cfg.demo_fraction, self.cfg.demo_anneal_frac)

    def bc_weight(self, fraction: float) -> float:
        """The BC term's weight at ``fraction`` of the frame budget."""
        return float(self.cfg.bc_weight) * bc_factor(fraction, self.cfg.bc_anneal_frac)

    def before_training(self, run: Run) -> None:
        """``agent.bc_pretrain_steps`` behaviour-cloning steps of every member's actor, then the target actor
        set to it (the critic learns from the first update on)."""
        a, ag = self.cfg, self.agent
        if not a.bc_pretrain_steps:
            return
        last = pretrain_actor(ag.actor, self.demos, ag.streams.gens, a.bc_pretrain_steps, a.batch_size, a.bc_lr)
        if ag.has_target_actor():
            with torch.no_grad():
                ag.loss.target_actor_network_params.update_(ag.loss.actor_network_params.detach().clone())
        print(f"[eco_torchrl] BC pretraining: {a.bc_pretrain_steps} steps, last loss per member {last}")

    def on_samples(self, samples, fraction: float):
        f = self.share(fraction)
        return mix_demonstrations(samples, self.transitions, self.agent.streams.gens, f) if f > 0 else samples

    def loss_terms(self, fraction: float, step_actor: bool) -> tuple:
        w = self.bc_weight(fraction) if step_actor else 0.0
        if w <= 0:
            return ()
        obs, act = self.demos.sample(self.agent.streams.gens, self.cfg.batch_size)
        return (("loss_bc", bc_term, (obs, act, torch.tensor(w))),)


def build(run: Run) -> DemonstrationsLever | None:
    """The lever when ``agent.demo_oracle`` names an oracle run (else None)."""
    return DemonstrationsLever(run) if run.cfg.agent.demo_oracle else None
