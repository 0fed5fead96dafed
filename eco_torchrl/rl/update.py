"""The update: one gradient step of every loss of every member, compiled whole.

In the idiom of TorchRL's sota-implementations and LeanRL: the loss forward, the gradients
(``torch.autograd.grad``, traced into the graph), the per-member gradient clipping (tensor operations, no
loop over members), Adam's step (the learning rates held as tensors, so a schedule never recompiles) and
the target networks' Polyak update are one graph under one ``torch.compile`` (``agent.compile``;
``agent.compile=false`` runs the same function eagerly, with fused Adam). One graph, because Adam's
arithmetic runs on the optimiser's own state as torch's functional Adam (``adam_step_``): ``Optimizer.step``
breaks a graph twice by design. No host sync inside: the step returns, beside each member's losses, a
flag of whether they were finite, which the trainer reads once per batch. TD3's and CrossQ's delayed actor
steps are a second variant of the function (the compiler specialises on the flag), so each algorithm
compiles at most twice; once traced, a variant runs without evaluating its guards again (an input it was
not traced for is traced again). On a GPU, ``agent.cudagraph`` captures each variant as a CUDA graph
(tensordict's ``CudaGraphModule``; not exercised on this project's CPU machines)."""

from __future__ import annotations

import warnings

import torch
import torch._dynamo.config as dynamo
from tensordict import TensorDictBase
from torch.optim.adam import adam as functional_adam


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


def member_grad_norms(grads: list, members: int) -> torch.Tensor:
    """[P] the norm of each member's gradients ``grads`` [(gradient, member axis)]: what
    ``torch.nn.utils.clip_grad_norm_`` would compute for the member's network alone."""
    sq = [g.movedim(ax, 0).reshape(members, -1).pow(2).sum(1) for g, ax in grads]
    return torch.stack(sq).sum(0).sqrt() if sq else torch.zeros(members)


def clip_member_grads(grads: list, groups: list, max_norm: float, members: int) -> list:
    """``clip_grad_norm_(params, max_norm)`` per network and per member, as a function: ``grads`` one
    gradient (or None) per parameter, ``groups`` per network [(index in ``grads``, member axis)]; member m's
    gradients of a network scaled by min(1, max_norm / (their norm + 1e-6)). Returns the clipped list."""
    grads = list(grads)
    for group in groups:
        live = [(i, ax) for i, ax in group if grads[i] is not None]
        if not live:
            continue
        coef = (max_norm / (member_grad_norms([(grads[i], ax) for i, ax in live], members) + 1e-6)).clamp(max=1.0)
        for i, ax in live:
            shape = [1] * grads[i].ndim
            shape[ax] = members
            grads[i] = grads[i] * coef.view(shape)
    return grads


def init_adam_state(optimizer: torch.optim.Adam) -> list:
    """Adam's state of every parameter as its first step would create it (zero moments, step 0: the same
    arithmetic), so that the compiled update finds it; per group (the group, [its parameters' states])."""
    for g in optimizer.param_groups:
        for p in g["params"]:
            st = optimizer.state[p]
            if not st:
                on_device = bool(g.get("fused") or g.get("capturable"))
                dtype = torch.float64 if torch.get_default_dtype() == torch.float64 else torch.float32  # (as Adam's)
                st["step"] = torch.zeros((), dtype=dtype, device=p.device if on_device else "cpu")
                st["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                st["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                if g["amsgrad"]:
                    st["max_exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
    return [(g, [optimizer.state[p] for p in g["params"]]) for g in optimizer.param_groups]


def adam_step_(groups: list, grads: list) -> None:
    """``optimizer.step()``'s arithmetic (torch's functional Adam, single-tensor form) on the optimiser's own
    parameters and state (``init_adam_state``), with ``grads`` in the optimiser's parameter order; a
    parameter without a gradient is not stepped. Inside the compiled update this is what keeps it one graph:
    ``Optimizer.step`` breaks the graph twice by design, and again after a traced backward."""
    i = 0
    for g, states in groups:
        ps = g["params"]
        live = [(p, st, grads[i + k]) for k, (p, st) in enumerate(zip(ps, states)) if grads[i + k] is not None]
        i += len(ps)
        if not live:
            continue
        functional_adam(
            [p for p, _, _ in live],
            [gr for _, _, gr in live],
            [st["exp_avg"] for _, st, _ in live],
            [st["exp_avg_sq"] for _, st, _ in live],
            [st["max_exp_avg_sq"] for _, st, _ in live] if g["amsgrad"] else [],
            [st["step"] for _, st, _ in live],
            foreach=False,
            capturable=bool(g.get("capturable", False)),
            differentiable=False,
            has_complex=False,
            decoupled_weight_decay=bool(g.get("decoupled_weight_decay", False)),
            amsgrad=g["amsgrad"],
            beta1=g["betas"][0],
            beta2=g["betas"][1],
            lr=g["lr"],
            weight_decay=g["weight_decay"],
            eps=g["eps"],
            maximize=g["maximize"],
        )


class Update:
    """``update(batch, step_actor)``: one step of the agent on a member-major flat batch [P x n]
    (``population.member_batch``); returns ({loss name: [P] each member's mean}, finite flag), tensors
    only. Each member's loss is its own mean, so their sum gives each member its own gradient."""

    def __init__(self, agent, grad_clip: float, compile: bool, cudagraph: bool = False):
        self.agent, self.grad_clip = agent, float(grad_clip)
        _ = agent.loss.in_keys  # TorchRL builds its keys lazily: resolved first, else the second step recompiles
        self.base_lrs = [float(g["lr"]) for g in agent.optimizer.param_groups]
        self.compiled = bool(compile)
        self._fns = {}  # (step_actor, extra terms' names) -> the step, compiled or not
        self.cudagraph = bool(cudagraph)
        self.refresh()

    def refresh(self) -> None:
        """Read the optimiser's groups and state (again after ``optimizer.load_state_dict``, which replaces
        them; an older checkpoint's learning rates are floats)."""
        opt = self.agent.optimizer
        for g in opt.param_groups:
            if not torch.is_tensor(g["lr"]):
                g["lr"] = torch.tensor(float(g["lr"]))
        self.lrs = [g["lr"] for g in opt.param_groups]  # tensors: written in place
        self.params = [p for g in opt.param_groups for p in g["params"]]
        index = {id(p): i for i, p in enumerate(self.params)}
        self.clip_index = [[(index[id(p)], ax) for p, ax in net] for net in self.agent.clip_groups or []]
        self.adam_groups = init_adam_state(opt) if self.compiled else None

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
        critics = ag.algorithm.critic_losses
        keys = critics + (("loss_actor",) if step_actor else ())
        w = batch.get("weight", None)  # prioritized replay's importance weights: on the critics' losses
        P, n = ag.members, batch.numel() // ag.members
        per = {}
        for k in keys:  # a loss [..., P x n] (REDQ's: one row per critic in front): each member's mean
            x = out.get(k).reshape(-1, P, n).transpose(0, 1)  # [P, rows per transition, n]
            x = x if w is None or k not in critics else x * w.view(P, 1, n)
            per[k] = x.reshape(P, -1).mean(-1)
        for (name, fn), args in zip(terms, inputs):
            per[name] = fn(ag, *args)
        total = sum(v.sum() for v in per.values())
        losses = {k: v.detach() for k, v in per.items()}, torch.isfinite(total.detach())  # (before the backward)
        if w is not None:  # each transition's new priority: its |TD error| (the root of its critics' losses)
            n = batch.numel()
            err = sum(out.get(k).detach().reshape(-1, n).sum(0) for k in critics)
            losses[0]["priority"] = err.clamp_min(0).sqrt() + 1e-6
        # the gradients of the losses only (DDPGLoss also returns pred_value, which is not detached)
        grads = torch.autograd.grad(total, self.params, allow_unused=True)
        if self.grad_clip > 0:  # each network of each member by its own norm
            grads = clip_member_grads(grads, self.clip_index, self.grad_clip, ag.members)
        with torch.no_grad():
            if self.adam_groups is not None and torch.compiler.is_compiling():
                adam_step_(self.adam_groups, grads)  # (one graph: see adam_step_)
            else:  # eagerly: the optimiser's own step (fused Adam where this build has it)
                for p, g in zip(self.params, grads):  # (contiguous: as backward() lays them out, which fused
                    p.grad = None if g is None else g.contiguous()  # Adam reads as it reads the parameter)
                ag.optimizer.step()
            if step_actor and ag.target_updater is not None:
                ag.target_updater.step()
        return losses

    def __call__(self, batch: TensorDictBase, step_actor: bool = True, terms: tuple = ()):
        """``terms``: (name, fn, inputs) of each extra loss term this step (see ``step``)."""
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
    After its first call, run with ``skip_guard_eval_unsafe`` (its guards, about 1e3 over TorchRL's loss and
    the optimiser's state, cost a tenth of an update): what it reads is the same objects every step, and a
    call that would need another graph raises, which is then traced again with the guards. Falls back to
    ``fn`` itself, with a warning, where compilation fails (no C++ compiler)."""
    compiled = torch.compile(fn, dynamic=False)
    if cudagraph:
        from tensordict.nn import CudaGraphModule  # lazy: only asked for on a GPU

        compiled = CudaGraphModule(compiled, warmup=3)
    state = {"fn": None}

    def run(*args):
        if state["fn"] is compiled:  # traced: its guards not evaluated again
            try:
                with compile_settings(), torch.compiler.set_stance(skip_guard_eval_unsafe=True):
                    return compiled(*args)
            except RuntimeError as e:  # an input it was not traced for: traced again below, guards and all
                if "skip_guard_eval_unsafe" not in str(e):
                    raise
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
