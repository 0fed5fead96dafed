"""The parts of a population of P training members that TorchRL does not have: a run of train.py is a
population of one, so every run goes through them.

A member is one training run: its own seed (network initialisation, exploration noise, warm-up
actions, replay draws, event draws), reward weights, replay data, gradient-clipping norm, optimiser
state, target networks and SWA average. The members' networks are stacked (one parameter tensor of
leading dim P per layer, ``StackedMLP``) and run as one batched matmul over tensordicts of batch
[P, ...]; TorchRL's losses (DDPGLoss, TD3Loss, SACLoss), collector, storage, target updates and Adam
are unchanged (Adam, the Polyak update and the SWA average are elementwise, so one over the stacked
tensors is P of them, bit for bit). Written here, and why:

- ``StackedLinear`` / ``StackedMLP``: TorchRL's ``MLP`` holds one network; ``torch.baddbmm`` over the
  stacked weights gives each member what ``nn.Linear`` (``addmm``) gives it alone (bit for bit from 7
  rows of input on; MKL takes another path for 1-6 rows: float-level differences). A population of one
  runs ``nn.Linear``'s own kernel.
- ``MemberStreams``: one random stream per member. TorchRL's exploration modules, ``spec.rand`` and the
  replay sampler draw from the global generator over the whole batch, so a member's draws would depend
  on the population; here each member's draws come from its own generator, in the order a lone run
  draws them (a population of one draws from the global generator itself, as before).
- ``MemberOU`` / ``MemberGaussian`` / ``MemberWarmup``: TorchRL's OU and Gaussian noise modules and the
  uniform warm-up with the draws taken per member (everything else, the annealing and the projection
  into the action bounds, is TorchRL's).
- ``MemberReplay``: TorchRL's ``LazyTensorStorage`` holds items of P transitions (the members extend in
  lockstep); each member samples its own indices (TorchRL's samplers draw one index set for all).
- ``member_batch``: a batch [P, n] goes to TorchRL's losses member-major and flat ([P x n]: the stacked
  layers read each member's rows; TorchRL's losses run about 1 ms faster per update on a 1-D batch than
  on a 2-D one), with ``reduction="none"``; the update (``update.py``) takes each member's mean and sums
  them, so member p's gradient is its own loss's, and clips each member's gradients by its own norm.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import expand_as_right
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import AdditiveGaussianModule, OrnsteinUhlenbeckProcessModule

from ..env.plan import tensor_plan


# ---------------------------------------------------------------- stacked networks
class StackedLinear(nn.Module):
    """P linear layers: ``weight`` [P, out, in], ``bias`` [P, out]; input [P, ..., in] -> [P, ..., out], or a
    member-major flat batch [P x n, in] -> [P x n, out] (what the losses get: ``member_batch``)."""

    def __init__(self, members: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(members, out_features, in_features))
        self.bias = nn.Parameter(torch.empty(members, out_features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        P, shape = self.weight.shape[0], x.shape
        if P == 1:  # one member: nn.Linear's own kernel (addmm), so a lone run is what it was
            y = nn.functional.linear(x.reshape(-1, shape[-1]), self.weight[0], self.bias[0])
        else:
            y = torch.baddbmm(self.bias.unsqueeze(1), x.reshape(P, -1, shape[-1]), self.weight.transpose(1, 2))
        return y.reshape(*shape[:-1], self.weight.shape[1])


class StackedLayerNorm(nn.Module):
    """P ``nn.LayerNorm``s over the last dim: ``weight``, ``bias`` [P, width]; the inputs of ``StackedLinear``."""

    def __init__(self, members: int, width: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(members, width))
        self.bias = nn.Parameter(torch.zeros(members, width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        P, shape = self.weight.shape[0], x.shape
        if P == 1:
            return nn.functional.layer_norm(x, shape[-1:], self.weight[0], self.bias[0])
        y = nn.functional.layer_norm(x, shape[-1:]).reshape(P, -1, shape[-1])
        return torch.addcmul(self.bias.unsqueeze(1), y, self.weight.unsqueeze(1)).reshape(shape)


class StackedMLP(nn.Sequential):
    """P MLPs of one shape (ReLU between the layers), laid out as TorchRL's ``MLP`` (layer i at index
    2i), so a member's state dict has the keys of the lone network; ``norm``: a LayerNorm after each
    hidden layer, before its ReLU (as TorchRL's ``MLP(norm_class=nn.LayerNorm)``, layer i at index 3i)."""

    def __init__(self, members: int, in_features: int, out_features: int, num_cells: list, norm: bool = False):
        sizes = [in_features, *num_cells, out_features]
        layers = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(StackedLinear(members, a, b))
            if i < len(sizes) - 2:
                if norm:
                    layers.append(StackedLayerNorm(members, b))
                layers.append(nn.ReLU())
        super().__init__(*layers)
        self.members = members

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        """As TorchRL's ``MLP``: several inputs (a critic's observation and action) are concatenated."""
        x = torch.cat(inputs, -1) if len(inputs) > 1 else inputs[0]
        for m in self:
            x = m(x)
        return x

    @torch.no_grad()
    def init_member_(self, p: int) -> None:
        """Member p initialised as ``nn.Linear`` initialises itself (uniform in +-1/sqrt(fan_in), weight
        then bias, layer by layer), from the global generator: under ``torch.manual_seed(seed)`` the
        weights of a lone TorchRL ``MLP`` built the same way."""
        for m in self:
            if isinstance(m, StackedLinear):
                w = torch.empty(m.weight.shape[1:])
                nn.init.kaiming_uniform_(w, a=math.sqrt(5))
                bound = 1 / math.sqrt(w.shape[1]) if w.shape[1] > 0 else 0
                m.weight[p].copy_(w)
                m.bias[p].copy_(torch.empty(m.bias.shape[1:]).uniform_(-bound, bound))
            elif isinstance(m, StackedLayerNorm):
                m.weight[p].fill_(1.0)
                m.bias[p].zero_()


def is_member_tensor(key: str) -> bool:
    """Whether a state-dict entry is one of the stacked networks' tensors (leading dim: the members), or the
    SAC family's temperatures (their actors' ``log_alpha`` [P]; not TorchRL's own, held at 1)."""
    return key.endswith((".weight", ".bias", ".log_alpha")) or key in ("weight", "bias")


def member_state(state: dict, p: int, members: int) -> dict:
    """Member p's part of a module's ``state_dict``: its stacked tensors sliced to one member (the
    member axis kept, of size 1), the rest as is; a population of one: all of it (its networks may hold
    tensors of no member axis, such as CrossQ's batch-renorm layers)."""
    if members == 1:
        return {k: v.clone() if torch.is_tensor(v) else v for k, v in state.items()}
    return {
        k: (v.narrow(member_axis(k), p, 1).clone() if is_member_tensor(k) and torch.is_tensor(v) else v)
        for k, v in state.items()
    }


def stacked_state(states: list) -> dict:
    """The inverse of ``member_state``: the members' states joined into one (their other entries must agree)."""
    return {
        k: (torch.cat([s[k] for s in states], member_axis(k)) if is_member_tensor(k) and torch.is_tensor(v) else v)
        for k, v in states[0].items()
    }


def lone_actor_state(state: dict) -> dict:
    """An actor state dict in the stacked format of one member ([1, ...]) from one of either format
    (the unstacked format holds a lone ``MLP``'s [out, in] tensors)."""

    def lone(k, v):
        return torch.is_tensor(v) and k.endswith(("weight", "bias")) and v.ndim == (2 if k.endswith("weight") else 1)

    return {k: (v.unsqueeze(0) if is_member_tensor(k) and lone(k, v) else v) for k, v in state.items()}


# ---------------------------------------------------------------- random streams
class MemberStreams:
    """One generator per member: member p's starts in the state the global generator has after
    ``torch.manual_seed(seed_p)`` and the member's network initialisation (``make_agent``), so that its draws
    do not depend on the other members. Without ``states``: one stream, the global generator itself (for
    the builders used on their own)."""

    def __init__(self, states: list | None = None):
        if states is None:
            self.gens = [torch.default_generator]
        else:
            self.gens = []
            for s in states:
                g = torch.Generator()
                g.set_state(s)
                self.gens.append(g)

    def __len__(self) -> int:
        return len(self.gens)

    def states(self) -> list:
        return [g.get_state() for g in self.gens]

    def set_states(self, states: list) -> None:
        for g, s in zip(self.gens, states, strict=True):
            g.set_state(s)


class MemberOU(OrnsteinUhlenbeckProcessModule):
    """TorchRL's OU exploration with member p's increments drawn from member p's generator: the process
    x' = x + theta (mu - x) dt + sigma sqrt(dt) z (``_OrnsteinUhlenbeckProcess.add_sample``'s arithmetic,
    term by term), restarted at ``is_init``; the annealing and the projection are TorchRL's own."""

    def __init__(self, *args, streams: MemberStreams, **kwargs):
        super().__init__(*args, **kwargs)
        self.streams = streams

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        from torchrl.envs.utils import ExplorationType, exploration_type  # lazy: torchrl.envs imports torchrl.modules

        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        ou = self.ou
        is_init = tensordict.get(self.is_init_key, None)
        if is_init is not None and is_init.ndim > 1 and is_init.shape[-1] == 1:
            is_init = is_init.squeeze(-1)
        prev, steps = ou._make_noise_pair(tensordict, tensordict, is_init)
        prev = prev + ou.x0
        z = torch.cat(
            [
                torch.randn(c.shape, generator=g, dtype=c.dtype)
                for c, g in zip(prev.chunk(len(self.streams)), self.streams.gens, strict=True)  # (cpu generators)
            ]
        ).to(prev.device)
        noise = (
            prev
            + ou.theta * (ou.mu - prev) * ou.dt
            + ou.current_sigma(expand_as_right(steps, prev)) * math.sqrt(ou.dt) * z
        )
        tensordict.set(ou.noise_key, noise - ou.x0)
        tensordict.set(ou.key, tensordict.get(ou.key) + self.eps * noise)
        tensordict.set(ou.steps_key, steps + 1)
        return tensordict


class MemberGaussian(AdditiveGaussianModule):
    """TorchRL's additive Gaussian exploration with member p's noise from member p's generator."""

    def __init__(self, *args, streams: MemberStreams, **kwargs):
        super().__init__(*args, **kwargs)
        self.streams = streams

    def _add_noise(self, action: torch.Tensor) -> torch.Tensor:
        mean = self.mean.expand(action.shape).to("cpu", action.dtype)
        std = self.std.expand(action.shape).to("cpu", action.dtype)
        noise = torch.cat(
            [
                torch.normal(m, s, generator=g)
                for m, s, g in zip(  # (cpu generators)
                    mean.chunk(len(self.streams)), std.chunk(len(self.streams)), self.streams.gens, strict=True
                )
            ]
        ).to(action.device)
        return self.spec[self.action_key].project(action + noise * self.sigma)


class MemberWarmup(TensorDictModuleBase):
    """Uniform random actions in the spec while ``active`` (the warm-up), else ``policy``: ``spec.rand``'s
    draw (uniform in [low, high]) with member p's from member p's generator."""

    in_keys = ["observation"]
    out_keys = ["action"]

    def __init__(self, policy, action_spec, streams: MemberStreams):
        super().__init__()
        # (not ``spec``: TorchRL's collector reads a policy's ``spec`` as the spec of its outputs)
        self.policy, self.bounds, self.streams, self.active = policy, action_spec, streams, True

    def forward(self, td):
        if not self.active:
            return self.policy(td)
        lo, hi = self.bounds.space.low, self.bounds.space.high
        shape = (*td.batch_size, *self.bounds.shape)
        parts = [
            torch.zeros((n, *shape[1:]), dtype=self.bounds.dtype).uniform_(generator=g)
            for n, g in zip(_sizes(shape[0], len(self.streams)), self.streams.gens, strict=True)
        ]
        td.set("action", (torch.cat(parts) * (hi - lo) + lo).clamp(lo, hi).to(td.device or "cpu"))
        return td


def _sizes(n: int, members: int) -> list:
    if n % members:
        raise ValueError(f"a batch of {n} slots does not split into {members} members")
    return [n // members] * members


# ---------------------------------------------------------------- replay
class MemberReplay:
    """Each member's replay data in one TorchRL ``LazyTensorStorage`` of items of P transitions (the
    members add the same number of transitions at every batch); draws with replacement, member p's indices
    from member p's generator. Uniform (a population of one: what TorchRL's ``RandomSampler`` draws), or
    prioritized (``alpha`` given: proportional to priority^alpha, each transition's priority stored with it
    as ``"priority"``, a new one at the largest so far; what TorchRL's ``PrioritizedSampler`` does, whose C++
    extension does not load with this torch)."""

    def __init__(self, capacity: int, streams: MemberStreams, device="cpu", alpha: float | None = None):
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity, device=device))
        self.streams, self.members = streams, len(streams)
        self._cols = torch.arange(self.members, device=device)[:, None]
        self.alpha = alpha

    def __len__(self) -> int:
        return len(self.buffer)

    def extend(self, td: TensorDictBase) -> None:
        """``td`` [P, n]: member p's n new transitions in row p."""
        if self.alpha is not None:
            top = self._priority().amax(0) if len(self.buffer) else torch.ones(self.members)
            td = td.clone(False).set("priority", top[:, None].expand(td.shape).to(self._cols.device))
        self.buffer.extend(td.transpose(0, 1).contiguous())

    def _priority(self) -> torch.Tensor:
        """[size, P]: the stored priorities (a view of the storage)."""
        return self.buffer.storage._storage.get("priority")[: len(self.buffer)]

    def sample(self, n: int, beta: float = 1.0) -> TensorDictBase:
        """[P, n]: n transitions of each member's own data; prioritized, with their ``"index"`` (for
        ``set_priority``) and importance weights ``"weight"`` ((size x prob)^-beta over its largest in the
        member's data, as Schaul et al. 2016)."""
        size = len(self.buffer)
        if size == 0:
            raise RuntimeError("the replay buffer is empty")
        if self.alpha is None:
            idx = torch.stack([torch.randint(0, size, (n,), generator=g) for g in self.streams.gens])
            return self.buffer.storage[(idx.to(self._cols.device), self._cols)]
        prob = self._priority().T.double().pow(self.alpha)  # [P, size]
        prob = prob / prob.sum(1, keepdim=True)
        idx = torch.stack([torch.multinomial(prob[p], n, True, generator=g) for p, g in enumerate(self.streams.gens)])
        w = (size * prob.gather(1, idx)).pow(-beta)
        w = w / (size * prob.amin(1, keepdim=True)).pow(-beta)
        out = self.buffer.storage[(idx, self._cols)].exclude("priority")
        return out.set("index", idx).set("weight", w.float())

    def set_priority(self, index: torch.Tensor, priority: torch.Tensor) -> None:
        """The transitions ``index`` [P, n] (of ``sample``) get ``priority`` [P, n] (> 0)."""
        if self.alpha is not None:
            self.buffer.storage._storage.get("priority")[index, self._cols] = priority.to(torch.float32)

    def dumps(self, path) -> None:
        self.buffer.dumps(path)

    def loads(self, path) -> None:
        self.buffer.loads(path)


# ---------------------------------------------------------------- the update
def member_axis(key: str) -> int:
    """The member axis of a stacked tensor: 1 in the twin critics' parameters (TD3's, SAC's: TorchRL
    stacks its twins in front, [2, P, ...]), else 0."""
    return 1 if "qvalue_network_params" in key else 0


def member_batch(sample: TensorDictBase) -> TensorDictBase:
    """A batch [P, n] (member p's transitions in row p) as the losses take it: [P x n], member-major."""
    return sample.reshape(-1)


def member_batches(samples: TensorDictBase) -> tuple:
    """The ``U`` batches of ``samples`` [P, U, n], each as ``member_batch`` of ``samples[:, i]``, in one
    reshape: [P x n] member-major."""
    return samples.transpose(0, 1).reshape(samples.shape[1], -1).unbind(0)


class MembersPolicy(TensorDictModuleBase):
    """A stacked module (input [P, B]) run on the env's flat batch of P x B member-major slots: the
    batch viewed as [P, B] and the outputs written back flat."""

    def __init__(self, module, members: int):
        super().__init__()
        self.module, self.members = module, members
        self.in_keys, self.out_keys = list(module.in_keys), list(module.out_keys)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        n = td.batch_size[0]
        sub = td.select(*self.in_keys).reshape(self.members, n // self.members)
        out = self.module(sub)
        for k in self.out_keys:
            td.set(k, out.get(k).reshape(n, *out.get(k).shape[2:]))
        return td

    def tensor_plan(self):
        """``forward`` over a dict of tensors (``env.plan``; None when the stacked module has no plan)."""
        inner, P = tensor_plan(self.module), self.members
        if inner is None:
            return None

        def plan(d: dict) -> None:
            n = d[self.in_keys[0]].shape[0]
            sub = {k: d[k].reshape(P, n // P, *d[k].shape[1:]) for k in self.in_keys}
            inner(sub)
            for k in self.out_keys:
                d[k] = sub[k].reshape(n, *sub[k].shape[2:])

        return plan
