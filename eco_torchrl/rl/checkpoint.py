"""Checkpoints: plain-data state files (read with ``torch.load(weights_only=True)``, so a file from
elsewhere cannot run code), atomic writes, every RNG state, and the checks on a replay-buffer dump.
``Checkpointer`` saves and restores a training run (agent, optimiser, exploration, progress,
RNGs, observation statistics, replay buffer)."""

from __future__ import annotations

import io
import os
import pickle
import random
import shutil
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from ..params import EcoError
from .population import member_state


class TrainingError(EcoError, RuntimeError):
    """Training cannot go on (NaN/inf in losses or actions, bad checkpoint)."""


def rng_state(env) -> dict:
    """Every RNG state as plain data (tensors, lists, numbers, strings): loadable with weights_only."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "env": env.rng_state(),
        "preview_noise": env.preview_noise_state(),
        "numpy": {
            "kind": str(kind),
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(gauss),
        },
        "python": {"version": version, "internal": list(internal), "gauss_next": gauss_next},
    }


def set_rng_state(s: dict, env) -> None:
    torch.set_rng_state(s["torch"])
    n, p = s["numpy"], s["python"]
    np.random.set_state(
        (n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    random.setstate((p["version"], tuple(p["internal"]), p["gauss_next"]))
    env.set_rng_state(s["env"])
    if "preview_noise" in s:  # (absent from checkpoints written before it was kept: their runs restart it)
        env.set_preview_noise_state(s["preview_noise"])


def atomic_save(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


# What rebuilding a numpy array needs (no code of the file runs): the older checkpoint
# format holds numpy's RNG keys as an array.
_NUMPY_ARRAY_GLOBALS = [
    getattr(np, "_core", getattr(np, "core", None)).multiarray._reconstruct,
    np.ndarray,
    np.dtype,
    type(np.dtype(np.uint32)),
]


# Checkpoints hold plain data only (tensors, dict/list/tuple, str, int, float, bool, None) and are
# read with torch.load(weights_only=True): a checkpoint from elsewhere cannot run code.
def load_checkpoint(path: str | Path) -> dict:
    """The state saved by ``Trainer.save``; a file that is not plain data (a pickled object, which
    could run code) or not a checkpoint at all is a ``TrainingError`` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise TrainingError(f"checkpoint not found: {path}")
    try:
        with torch.serialization.safe_globals(_NUMPY_ARRAY_GLOBALS):
            s = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        if "weights_only" in str(e) or "Unsupported global" in str(e) or "Weights only load failed" in str(e):
            glob = next((ln.strip() for ln in str(e).splitlines() if "Unsupported global" in ln), "")
            raise TrainingError(
                f"{path}: refused: the checkpoint holds pickled objects, not just tensors and plain "
                f"data, and loading those could run code from the file ({glob or type(e).__name__}). "
                f"eco_torchrl checkpoints never hold any: load only checkpoints written by train.py"
            ) from None
        raise TrainingError(
            f"{path}: unreadable checkpoint ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
        ) from None
    if not isinstance(s, dict) or not isinstance(s.get("config"), dict):
        raise TrainingError(f"{path}: not an eco_torchrl checkpoint (no saved config)")
    return migrate(s)


# keys of older releases that are gone: (node, key, the value that meant "off"); a checkpoint with the key off
# loads as if it never had it; one trained with it on keeps it under "retired" (its policy loads, it cannot resume)
RETIRED_KEYS = (  # (node, key, its value when off)
    ("agent", "critic_obs", []),  # critic-only inputs, retired in 0.4.0 (docs/preview.md)
    ("agent", "demo_extra", []),  # relabelled states and stress scenarios as demonstrations, retired in 0.4.0
)


def migrate(s: dict) -> dict:
    """A checkpoint of any earlier release in the current format, the one home of every older format: the
    retired config keys taken out (``RETIRED_KEYS``; a value that was on is kept in ``s["retired"]``), the RNG
    states of one replica (a single generator state, before one per replica) as one-element lists, a lone
    run's own random stream (before one stream per member) as ``rng.streams``, numpy's and Python's states as
    dicts (they were pickled tuples)."""
    cfg, retired = s["config"], {}
    for node, key, off in RETIRED_KEYS:
        value = (cfg.get(node) or {}).pop(key, off) if isinstance(cfg.get(node), dict) else off
        if value != off:
            retired[f"{node}.{key}"] = value
    if retired:
        s["retired"] = retired
    rng = s.get("rng")
    if isinstance(rng, dict):
        for k in ("env", "preview_noise"):  # one replica's state (a generator's, or the env's draws) as a list
            if torch.is_tensor(rng.get(k)) or isinstance(rng.get(k), dict):
                rng[k] = [rng[k]]
        if "streams" not in rng and torch.is_tensor(rng.get("torch")) and "members" not in s:
            rng["streams"] = [rng["torch"]]
        p = rng.get("python")
        if isinstance(p, tuple):
            rng["python"] = {"version": p[0], "internal": list(p[1]), "gauss_next": p[2]}
        n = rng.get("numpy")
        if isinstance(n, tuple):
            kind, keys, pos, has_gauss, gauss = n
            rng["numpy"] = {
                "kind": str(kind),
                "keys": torch.from_numpy(np.asarray(keys).astype(np.int64)),
                "pos": int(pos),
                "has_gauss": int(has_gauss),
                "cached_gaussian": float(gauss),
            }
    return s


BUFFER_DIR = "replay_buffer"  # in a run dir, beside last.pt
BUFFER_FILES = (".json", ".memmap")  # what TorchRL's replay buffer dump holds once eco_torchrl has tidied it


def check_buffer_dir(bdir: Path) -> None:
    """Refuse a replay_buffer/ dir holding anything but JSON metadata and raw memmap arrays: TorchRL's
    loader unpickles ``prefetch.pkl`` and tensordict's pickle sidecars (code from the file) if present."""
    for f in sorted(Path(bdir).rglob("*")):
        if f.is_file() and f.suffix not in BUFFER_FILES:
            if f.name == "prefetch.pkl" and _empty_prefetch_state(f):
                continue  # written by runs before this check: TorchRL's empty prefetch state, plain data
            raise TrainingError(
                f"{f}: refused: a replay buffer holds only .json and .memmap files; "
                f"this file could run code when loaded (pickle)"
            )


def buffer_dir(run_dir: Path) -> Path | None:
    """The whole replay-buffer dump in ``run_dir``: ``replay_buffer/`` or, where a kill fell between
    ``Checkpointer.save``'s two renames, ``replay_buffer.old/``; None where there is none. A
    ``replay_buffer.tmp/`` is never read (a dump the kill interrupted)."""
    for d in (run_dir / BUFFER_DIR, run_dir / (BUFFER_DIR + ".old")):
        if d.is_dir():
            if not (d / "buffer_metadata.json").is_file():
                raise TrainingError(
                    f"{d}: an incomplete replay-buffer dump (no buffer_metadata.json): delete "
                    f"it to resume without the buffer"
                )
            return d
    return None


def _empty_prefetch_state(f: Path) -> bool:
    """Whether ``f`` unpickles to plain data without importing anything (checked by a restricted
    unpickler, so nothing in the file runs)."""

    class _Plain(pickle.Unpickler):
        def find_class(self, module, name):
            raise pickle.UnpicklingError(f"{module}.{name}")

    try:
        obj = _Plain(io.BytesIO(f.read_bytes())).load()
    except Exception:
        return False
    return isinstance(obj, dict) and not obj.get("queue")


class Checkpointer:
    """Saves and restores a training run in ``run_dir``: ``<name>.pt`` (plain data) and, with the
    last checkpoint, the replay buffer in ``replay_buffer/``."""

    def __init__(self, run_dir: Path, agent, buffer, env, extra: dict):
        self.run_dir, self.agent, self.buffer, self.env, self.extra = Path(run_dir), agent, buffer, env, extra

    def state(self, progress: dict, rollout: dict | None = None) -> dict:
        ag = self.agent
        rng = {**rng_state(self.env), "streams": ag.streams.states()}  # with each member's own stream
        return {
            "algo": ag.algo,
            "rollout": rollout or {},
            "loss": ag.loss.state_dict(),
            "actor": ag.export_state(),
            "explore": ag.explore.state_dict() if ag.explore is not None else {},
            "swa": ag.swa.state_dict() if ag.swa is not None else {},
            "optimizer": ag.optimizer.state_dict(),
            "progress": progress,
            "rng": rng,
            **self.extra,
        }

    def save(
        self,
        name: str,
        progress: dict,
        with_buffer: bool = False,
        rollout: dict | None = None,
        extra: dict | None = None,
    ) -> Path:
        """Write ``<name>.pt`` atomically. With ``with_buffer`` the replay buffer is dumped first, to
        ``replay_buffer.tmp/``, and put in place by renames only: the old dump becomes
        ``replay_buffer.old/`` and the new one ``replay_buffer/`` (each one ``os.replace``), and only
        then is the old one deleted. So ``replay_buffer/`` is always a whole dump, whenever the process
        is killed; a kill between the two renames leaves only ``.old``, which ``load`` takes. A kill
        before last.pt is written leaves last.pt one interval older than the buffer (harmless on
        resume), never a torn checkpoint."""
        if with_buffer:
            bdir = self.run_dir / BUFFER_DIR
            tmp, old = bdir.with_name(BUFFER_DIR + ".tmp"), bdir.with_name(BUFFER_DIR + ".old")
            shutil.rmtree(tmp, ignore_errors=True)
            self.buffer.dumps(tmp)
            (tmp / "prefetch.pkl").unlink(missing_ok=True)  # a pickle (of no prefetch state here): never written
            if bdir.exists():
                shutil.rmtree(old, ignore_errors=True)
                os.replace(bdir, old)
            os.replace(tmp, bdir)
            shutil.rmtree(old, ignore_errors=True)
        path = self.run_dir / f"{name}.pt"
        atomic_save({**self.state(progress, rollout), **(extra or {})}, path)
        return path

    def load(self, path: Path, with_buffer: bool = True) -> dict:
        """Restore the agent, optimiser, exploration, RNGs (and the buffer); returns the checkpoint."""
        s = load_checkpoint(path)
        ag = self.agent
        if s.get("algo", "ddpg") != ag.algo or "optimizer" not in s:
            raise TrainingError(
                f"{path}: a checkpoint of agent {s.get('algo', 'ddpg')!r} written by an older "
                f"trainer (or another algorithm): cannot resume it as {ag.algo!r}"
            )
        try:
            ag.loss.load_state_dict(s["loss"])
        except RuntimeError as e:  # (e.g. the SAC family's before 0.10.0: one temperature in the loss)
            raise TrainingError(
                f"{path}: its {ag.algo} loss is laid out otherwise than this run's (another network width, "
                f"or an older release's layout), so it cannot resume here: {str(e).splitlines()[0][:200]}"
            ) from None
        if ag.explore is not None:
            ag.explore.load_state_dict(s["explore"])
        if ag.swa is not None:
            ag.swa.load_state_dict(s["swa"])
        ag.optimizer.load_state_dict(s["optimizer"])
        set_rng_state(s["rng"], self.env)
        bdir = buffer_dir(Path(path).parent)
        if with_buffer and bdir is not None:
            check_buffer_dir(bdir)
            self.buffer.loads(bdir)
        return s


# ---------------------------------------------------------------- a population's members and its rollout
def member_checkpoint(state: dict, agent, env, p: int, config: dict) -> dict:
    """Member p's checkpoint as a lone run writes it, cut from the population's ``state``
    (``Checkpointer.state``): its slices of the stacked networks, SWA average and optimiser, its own random
    stream and env replica's generators, its config; no rollout."""
    P = agent.members
    st = dict(state)
    st["loss"] = member_state(st["loss"], p, P)
    st["actor"] = member_state(st["actor"], p, P)
    st["swa"] = member_state(st["swa"], p, P) if st["swa"] else {}
    st["optimizer"] = member_optimizer_state(st["optimizer"], agent.member_axes, p, P)
    st["rng"] = {
        **st["rng"],
        "torch": agent.streams.gens[p].get_state(),
        "env": env.rng_state(p),
        "preview_noise": env.preview_noise_state(p),
    }
    st["rng"].pop("streams", None)
    st["config"] = config
    return st


def member_optimizer_state(sd: dict, axes: list, p: int, members: int) -> dict:
    """Member p's slice of a stacked optimiser's ``state_dict`` (``axes``: each parameter's member axis; a
    population of one: all of it)."""
    if members == 1:
        axes = [None] * len(axes)
    state = {}
    for i, st in sd["state"].items():
        ax = axes[int(i)]
        state[i] = {
            k: (v.narrow(ax, p, 1).clone() if ax is not None and v.ndim else v.clone()) if torch.is_tensor(v) else v
            for k, v in st.items()
        }  # (a copy: the state of this batch)
    return {"state": state, "param_groups": sd["param_groups"]}


def rollout_state(collector, env) -> dict | None:
    """The episodes in flight: the env's per-slot state and the collector's carried tensordict."""
    if collector is None:
        return None
    carrier = collector._carrier  # TorchRL keeps the next step's input here (no public accessor)
    return {"env": env.dynamic_state(), "carrier": carrier.clone().to_dict()}


def restore_rollout(collector, env, streams, s: dict) -> None:
    """Put back a checkpoint's rollout in flight and its RNG states (after the collector was built: building it
    reset the env and drew from the RNGs). A run alone's checkpoint without the members' streams (a member's
    own; ``migrate`` gives it ``streams``) holds its stream's state as ``torch``."""
    r = s.get("rollout")
    if r:
        env.set_dynamic_state(r["env"])
        collector._carrier.update(TensorDict(r["carrier"], batch_size=collector._carrier.batch_size))
    set_rng_state(s["rng"], env)
    streams.set_states(s["rng"]["streams"])
