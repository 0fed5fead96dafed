"""Learning from the oracle: its plans on the training events as (observation, action) demonstrations.

The oracle (``control/oracle``, ``python -m eco_torchrl.oracle split=train``) plans each training event
with the leader's whole future known. Its plan, replayed through the env, gives at every step the
observation the actor would have seen there (``physics.observation``, the gap range and the
normalisation of the training env) and the oracle's command: the pairs that

- ``agent.bc_pretrain_steps`` clone into the actor before reinforcement learning starts
  (behaviour-cloning pretraining), and
- ``agent.bc_weight`` keeps in the actor's loss as a TD3+BC-style term, bc_weight x the mean squared
  difference between the actor's action and the oracle's on a batch of demonstrations, decaying linearly
  to 0 over ``agent.bc_anneal_frac`` of the frame budget.

Only the training events' plans are ever read: the oracle file must be for exactly this run's training
events (their names, count and lengths) and env settings (``check_matches``), else ``DemonstrationError``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from ..control.oracle import trajectories as tj
from ..data import EventSet
from ..params import EcoError
from ..physics.observation import ObsSpec, trajectory_observation


class DemonstrationError(EcoError, ValueError):
    """An oracle file that is not this run's training events' (the message says what differs)."""


@dataclass
class Demonstrations:
    """The oracle's pairs: ``obs`` [M, d] (as the actor sees them: gap range and normalisation applied),
    ``action`` [M, 1] (its commands), from ``events`` training events."""

    obs: torch.Tensor
    action: torch.Tensor
    events: int

    def __len__(self) -> int:
        return self.obs.shape[0]

    def to(self, device) -> "Demonstrations":
        return Demonstrations(self.obs.to(device), self.action.to(device), self.events)

    def sample(self, gens: list, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """[P, n, d] observations and [P, n, 1] actions, member p's ``n`` drawn from its generator ``gens[p]``."""
        idx = torch.stack([torch.randint(0, len(self), (n,), generator=g) for g in gens]).to(self.obs.device)
        return self.obs[idx], self.action[idx]


def oracle_demonstrations(path, train: EventSet, env_cfg, observe, loc=None, scale=None) -> Demonstrations:
    """The pairs of the oracle run ``path`` (a run dir or its ``oracle_trajectories.pt``) on the training
    events ``train``: its plan replayed through the env (``env_cfg``: the run's), the observation of
    ``env.obs`` at every step that has a command, through ``observe`` (the gap range) and the normalisation
    (``loc``, ``scale``; None: none)."""
    try:
        d = tj.load(path)
        tj.check_matches(d, train, env_cfg, f"agent.demo_oracle={path}: ")
    except tj.OracleFileError as e:
        raise DemonstrationError(
            f"{e} (demonstrations come from the training events only: solve them with "
            "python -m eco_torchrl.oracle split=train and the run's data settings)"
        ) from None
    if d.get("string") is not None:
        raise DemonstrationError(f"agent.demo_oracle={path}: a string's oracle; the car-alone oracle is needed")
    dt = float(env_cfg.dt)
    traj = tj.replay(train, d["accel"], env_cfg)
    spec = ObsSpec.of(env_cfg)
    a0 = train.human_accel(dt)[:, 0]
    obs = trajectory_observation(
        spec, traj["v"], traj["gap"], traj["rel"], traj["accel"], a0, train.td["v_lead"], dt, train.length
    ).float()
    T = obs.shape[1]
    L = traj["length"].long()
    acts = torch.arange(T)[None, :] < (L - 1)[:, None]  # the steps t = 0..L-2 of a command
    plan = d["accel"][:, :T].float().clamp(float(env_cfg.a_min), float(env_cfg.a_max))
    if plan.shape[1] < T:
        plan = torch.cat([plan, plan.new_zeros(plan.shape[0], T - plan.shape[1])], 1)
    x = observe(obs[acts])
    if loc is not None:
        x = (x - loc) / scale
    return Demonstrations(x, plan[acts].unsqueeze(-1), len(train))


def bc_loss(actor, demos: Demonstrations, gens: list, n: int) -> torch.Tensor:
    """[P] each member's mean squared difference between its action and the oracle's on ``n`` demonstrations
    of its own draw (``actor``: the stacked deterministic actor, input [P, n, d])."""
    obs, act = demos.sample(gens, n)
    out = actor(TensorDict({"observation": obs}, list(obs.shape[:-1]))).get("action")
    return (out - act).pow(2).mean(dim=(-2, -1))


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
