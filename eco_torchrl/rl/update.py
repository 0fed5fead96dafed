"""The update: one gradient step of every loss of every member, compiled whole.

In the idiom of TorchRL's sota-implementations and LeanRL: the loss forward, the backward, the per-member
gradient clipping (tensor operations, no loop over members), the optimiser step (the learning rates held
as tensors, so a schedule never recompiles) and the target networks' Polyak update are one function
under one ``torch.compile`` (``agent.compile``; ``agent.compile=false`` runs the same function eagerly,
with fused Adam). No host sync inside: the step returns, beside each member's losses, a flag of whether
they were finite, which the trainer reads once per batch. TD3's and CrossQ's delayed actor steps are a
second variant of the function (the compiler specialises on the flag), so each algorithm compiles at
most twice. On a GPU, ``agent.cudagraph`` captures each variant as a CUDA graph (tensordict's
``CudaGraphModule``; not exercised on this project's CPU machines)."""

from __future__ import annotations

import warnings

import torch
import torch._dynamo.config as dynamo
from tensordict import TensorDictBase


def adam(groups: list, compiled: bool) -> torch.optim.Adam:
    """Adam over ``groups`` ([{"params", "lr"}]) with tensor learning rates: the single-tensor form under
    ``torch.compile`` (inductor fuses it; the foreach form takes no tensor lr on CPU), else fused Adam (one
    kernel over every tensor) where this build has it."""
    groups = [{**g, "lr": torch.tensor(float(g["lr"]))} for g in groups]
    if compiled:
        return torch.optim.Adam(groups, foreach=False)
    try:
        return torch.optim.Adam(groups, fused=True)
    except (RuntimeError, ValueError, TypeError):
        return torch.optim.Adam(groups, foreach=False)


def member_grad_norms(params: list, members: int) -> torch.Tensor:
    """[P] the norm of each member's gradients over ``params`` [(parameter, member axis)]: what
    ``torch.nn.utils.clip_grad_norm_`` would compute for the member's network alone."""
    sq = [p.grad.movedim(ax, 0).reshape(members, -1).pow(2).sum(1) for p, ax in params if p.grad is not None]
    return torch.stack(sq).sum(0).sqrt() if sq else torch.zeros(members)


@torch.no_grad()
def clip_member_grads_(groups: list, max_norm: float, members: int) -> None:
    """``clip_grad_norm_(params, max_norm)`` per network (``groups``: per network, [(parameter, member
    axis)]) and per member: member m's gradients scaled by min(1, max_norm / (their norm + 1e-6))."""
    for params in groups:
        if not any(p.grad is not None for p, _ in params):
            continue
        coef = (max_norm / (member_grad_norms(params, members) + 1e-6)).clamp(max=1.0)
        for p, ax in params:
            if p.grad is not None:
                shape = [1] * p.grad.ndim
                shape[ax] = members
                p.grad.mul_(coef.view(shape))


class Update:
    """``update(batch, step_actor)``: one step of the agent on a member-major flat batch [P x n]
    (``population.member_batch``); returns ({loss name: [P] each member's mean}, finite flag), tensors
    only. Each member's loss is its own mean, so their sum gives each member its own gradient."""

    def __init__(self, agent, grad_clip: float, compile: bool, cudagraph: bool = False):
        self.agent, self.grad_clip = agent, float(grad_clip)
        _ = agent.loss.in_keys  # TorchRL builds its keys lazily: resolved first, else the second step recompiles
        self.lrs = [g["lr"] for g in agent.optimizer.param_groups]  # tensors: written in place
        self.base_lrs = [float(lr) for lr in self.lrs]
        self.params = [p for g in agent.optimizer.param_groups for p in g["params"]]
        self.compiled = bool(compile)
        self._fns = {}  # (step_actor, extra terms' names) -> the step, compiled or not
        self.cudagraph = bool(cudagraph)

    def refresh(self) -> None:
        """Re-read the optimiser's groups after ``optimizer.load_state_dict`` (which replaces them; an older
        checkpoint's learning rates are floats)."""
        for g in self.agent.optimizer.param_groups:
            if not torch.is_tensor(g["lr"]):
                g["lr"] = torch.tensor(float(g["lr"]))
        self.lrs = [g["lr"] for g in self.agent.optimizer.param_groups]
        self.params = [p for g in self.agent.optimizer.param_groups for p in g["params"]]

    def set_lr_factor(self, factor: float) -> None:
        """Every learning rate at ``factor`` x its base (the schedule), in place: no recompilation."""
        for t, base in zip(self.lrs, self.base_lrs):
            t.fill_(base * float(factor))

    def step(self, batch: TensorDictBase, step_actor: bool, terms: tuple = (), inputs: tuple = ()):
        """The update itself (what is compiled). ``terms``: extra loss terms of plug-ins, (name, fn) with
        ``fn(agent, *its_inputs) -> [P]`` added to the losses; ``inputs``: each term's tensors, drawn outside
        (a term's random draws and schedules stay out of the compiled region)."""
        ag = self.agent
        out = ag.loss(batch)
        keys = ag.algorithm.critic_losses + (("loss_actor",) if step_actor else ())
        per = {k: out.get(k).reshape(ag.members, -1).mean(-1) for k in keys}
        for (name, fn), args in zip(terms, inputs):
            per[name] = fn(ag, *args)
        total = sum(v.sum() for v in per.values())
        losses = {k: v.detach() for k, v in per.items()}, torch.isfinite(total.detach())  # (before the backward)
        total.backward()  # the losses only: DDPGLoss also returns pred_value, which is not detached
        if self.grad_clip > 0:  # each network of each member by its own norm
            clip_member_grads_(ag.clip_groups, self.grad_clip, ag.members)
        ag.optimizer.step()
        if step_actor and ag.target_updater is not None:
            ag.target_updater.step()
        return losses

    def __call__(self, batch: TensorDictBase, step_actor: bool = True, terms: tuple = ()):
        """``terms``: (name, fn, inputs) of each extra loss term this step (see ``step``)."""
        self.agent.optimizer.zero_grad(set_to_none=True)  # (a group without gradients is not stepped)
        key = (bool(step_actor), tuple(name for name, _, _ in terms))
        fn = self._fns.get(key)
        if fn is None:
            fixed = tuple((name, f) for name, f, _ in terms)

            def eager(b, inputs):
                return self.step(b, key[0], fixed, inputs)

            fn = self._fns[key] = _compiled(eager, self.cudagraph, self.params) if self.compiled else eager
        return fn(batch, tuple(inputs for _, _, inputs in terms))


TRACING_WARNINGS = (  # (a tracer's warnings, none of which concern the user)
    ".*inline_inbuilt_nn_modules",  # tensordict's deprecation note on a torch.compile config flag
    ".*should not be instantiated",  # an autograd Function instantiated in TorchRL's distributions
    "The .grad attribute of a Tensor that is not a leaf",
)


class compile_settings:  # noqa: N801 - used as a context manager, like contextlib's
    """The compiler settings the update is traced and run under: the backward traced into the graph
    (``torch._dynamo.config.trace_autograd_ops``, where this torch has it) instead of a graph break at
    ``backward()``; set on entry, restored on exit (an attribute each way: 3 us, where ``config.patch``
    costs 17 us of every update)."""

    HAS = hasattr(dynamo, "trace_autograd_ops")

    def __enter__(self):
        if self.HAS:
            self.old, dynamo.trace_autograd_ops = dynamo.trace_autograd_ops, True
        return self

    def __exit__(self, *exc):
        if self.HAS:
            dynamo.trace_autograd_ops = self.old
        return False


def _compiled(fn, cudagraph: bool, params: list):
    """``torch.compile(fn)`` under ``compile_settings``; with ``cudagraph``, also captured as a CUDA graph.
    Falls back to ``fn`` itself, with a warning, where compilation fails (no C++ compiler)."""
    compiled = torch.compile(fn, dynamic=False)
    if cudagraph:
        from tensordict.nn import CudaGraphModule  # lazy: only asked for on a GPU

        compiled = CudaGraphModule(compiled, warmup=3)
    state = {"fn": None}

    def run(*args):
        with warnings.catch_warnings(), compile_settings():  # (the warnings: what the tracing meets in torch's,
            for message in TRACING_WARNINGS:  # tensordict's, torchrl's own code)
                warnings.filterwarnings("ignore", message=message)
            if state["fn"] is not None:
                return state["fn"](*args)
            try:
                out = compiled(*args)
                state["fn"] = compiled
                return out
            except Exception as e:  # noqa: BLE001 - any compiler failure: run eagerly
                if cudagraph:
                    raise
                warnings.warn(
                    f"torch.compile of the update failed ({type(e).__name__}: {str(e)[:200]}); running it eagerly",
                    RuntimeWarning,
                    stacklevel=2,
                )
                state["fn"] = fn
                for p in params:  # (what a failed first graph may have left)
                    p.grad = None
            return fn(*args)

    return run
