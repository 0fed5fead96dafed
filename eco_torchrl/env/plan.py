"""A TensorDict policy as a function over a plain dict of tensors (``tensor_plan``): the same modules, the same
operations on the same tensors, without TensorDict's per-call work (its key checks, its dispatch, a new
TensorDict per module). ``CarFollowingEnv.drive`` steps a policy through its plan when it has one: at an
evaluation's batch sizes that work costs more than the policy's arithmetic.

A plan is ``plan(d)``: it reads the module's ``in_keys`` from the dict ``d`` and writes its ``out_keys`` into it,
exactly what the module writes into a TensorDict of the same entries. The modules it knows: TensorDict's
``TensorDictSequential`` and ``TensorDictModule``, TorchRL's ``TanhModule`` and any ``Transform`` that keeps
``Transform.forward``; any other module that has a ``tensor_plan()`` method of its own (the safety filter,
``ReplicaPolicies``, the stacked members' policy). Anything else, or a module with hooks, has none
(``tensor_plan`` returns None) and is run as the TensorDict module it is."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs.transforms import Transform
from torchrl.modules import TanhModule

Plan = Callable[[dict], None]


def _plain(m) -> bool:
    """No hook on ``m`` itself (a hook could change what its call returns)."""
    return not any(getattr(m, h, None) for h in ("_forward_hooks", "_forward_pre_hooks", "_forward_hooks_with_kwargs"))


def _keys(keys) -> bool:
    return all(isinstance(k, str) for k in keys)


def tensor_plan(module) -> Plan | None:
    """``module``'s plan (see the module's docstring), or None when some part of it has none."""
    if not _plain(module):
        return None
    own = getattr(module, "tensor_plan", None)
    if callable(own):
        return own()
    if type(module) is TensorDictSequential:
        if module._select_before_return or module.partial_tolerant or module.inplace is False:
            return None
        parts = [tensor_plan(m) for m in module._module_iter()]
        if any(p is None for p in parts):
            return None

        def sequence(d: dict) -> None:
            for p in parts:
                p(d)

        return sequence
    if type(module) is TensorDictModule:
        if module._kwargs is not None or module.method is not None or module.method_kwargs or module.inplace is False:
            return None
        ins, outs, net = list(module.in_keys), list(module.out_keys), module.module
        if not (_keys(ins) and _keys(outs)):
            return None

        def call(d: dict) -> None:
            out = net(*[d[k] for k in ins])
            out = out if isinstance(out, tuple) else (out,)
            if len(out) != len(outs):
                raise RuntimeError(f"{module}: {len(out)} outputs for the out_keys {outs}")
            for k, v in zip(outs, out):
                if k != "_":
                    d[k] = v

        return call
    if type(module) is TanhModule and _keys(module.in_keys) and _keys(module.out_keys):
        return _tanh_plan(module)
    if isinstance(module, Transform) and type(module).forward is Transform.forward:
        pairs = list(zip(module.in_keys, module.out_keys))
        if not _keys(k for p in pairs for k in p):
            return None

        def transform(d: dict) -> None:
            for i, o in pairs:
                if i in d:
                    d[o] = module._apply_transform(d[i])
                elif not module.missing_tolerance:
                    raise KeyError(f"{module}: '{i}' not found")

        return transform
    return None


def _tanh_plan(m: TanhModule) -> Plan:
    """TorchRL's ``TanhModule.forward``, step for step."""

    def tanh(d: dict) -> None:
        for out_key, in_key in zip(m.out_keys, m.in_keys):
            low, high = getattr(m, f"{out_key}_low"), getattr(m, f"{out_key}_high")
            feature = d[in_key].tanh()
            if m.clamp:
                eps = torch.finfo(feature.dtype).resolution
                feature = feature.clamp(-1 + eps, 1 - eps)
            if m.non_trivial:  # (as TorchRL's: a dict, true whenever there is an out key)
                feature = low + (high - low) * (feature + 1) / 2
            d[out_key] = feature

    return tanh
