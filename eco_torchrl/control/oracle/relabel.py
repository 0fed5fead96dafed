"""DAgger-style relabelling: the oracle solved from the states a policy reached, not only from the recorded
starts (Ross et al. 2011's data aggregation, with the oracle as the expert).

A policy drives the training events (behind the safety filter, as it does in training); at ``per_event``
start steps per event, drawn with ``seed`` at least ``min_steps`` before the event's end, its state (speed,
gap) becomes the start of a sub-event that runs to the event's end (``data.events.restarted``). The oracle
solves each sub-event under its usual rules; the end-position rule holds the follower to the recorded
human's end position (the distance the human drove over the whole event, less what the policy drove
before the start), so a relabelled command never teaches the policy to fall behind. The plan's commands
at the policy's own states are what imitation lacked: the oracle's answer where the policy's mistakes
take it (``rl.levers.demonstrations`` reads the file beside the oracle's plans on the recorded starts).

The file records the sub-events by their parent event's name, start step and starting state, so that
they are rebuilt from the training events themselves (``events_of``): a relabelled file of other events
is refused.
"""

from __future__ import annotations

import torch

from ...data import EventSet
from ...data.events import DataError, restarted
from ...physics.metrics import event_distance

FORMAT = "eco_torchrl.relabel/1"


def starts(length: torch.Tensor, per_event: int, min_steps: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(event index, start step) of ``per_event`` distinct starts per event in 1 .. L - 1 - ``min_steps``
    (fewer where the event is shorter; none where it has no such step), drawn with ``seed``."""
    g = torch.Generator().manual_seed(int(seed))
    idx, t0 = [], []
    for i, L in enumerate(length.tolist()):
        n = int(L) - 1 - int(min_steps)  # candidates 1..n
        if n < 1:
            continue
        pick = torch.sort(torch.randperm(n, generator=g)[:per_event] + 1).values
        idx += [i] * len(pick)
        t0 += pick.tolist()
    return torch.tensor(idx, dtype=torch.long), torch.tensor(t0, dtype=torch.long)


def restart_events(es: EventSet, traj: dict, per_event: int, min_steps: int, seed: int, dt: float):
    """(the sub-events, their record): ``traj`` is the driver's trajectories on ``es`` (``v``, ``gap``,
    ``rel``, ``accel``, ``length``: the env's ``recorded``); its states at the drawn starts begin the
    sub-events, with its acceleration of the step before as the first jerk's a_prev, and its trajectories
    after them fill the sub-events' follower columns (the reference of a run's tables and the solver's
    starting point)."""
    L = torch.minimum(es.length, traj["length"].long())  # (a driver that collided ends early)
    idx, t0 = starts(L, per_event, min_steps, seed)
    if idx.numel() == 0:
        raise DataError(f"relabel: no event of {es.source} is longer than relabel.min_steps={min_steps} + 1 steps")
    v = traj["v"].double()
    end = event_distance(es.td["v"].double()[idx], es.length[idx], dt)  # where the human ended
    own = event_distance(v[idx], t0 + 1, dt)  # where the driver is at t0
    target = end - own
    v0, gap0 = v[idx, t0], traj["gap"].double()[idx, t0]
    a_init = traj["accel"].double()[idx, t0 - 1]  # t0 >= 1
    sub = restarted(es, idx, t0, v0, gap0, target, follower=traj, a_init=a_init)
    record = {
        "format": FORMAT,
        "parents": [es.names[i] for i in idx.tolist()],
        "t0": t0,
        "v0": v0,
        "gap0": gap0,
        "target_m": target,
        "a_init": a_init,
    }
    return sub, record


def events_of(record: dict, train: EventSet, where: str = "") -> EventSet:
    """The sub-events of a relabelling ``record``, rebuilt from the training events ``train`` (their
    leaders' rows; the follower starts at the recorded states): every parent must be one of them."""
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise DataError(f"{where}not a relabelling record")
    pos = {n: i for i, n in enumerate(train.names)}
    missing = [n for n in record["parents"] if n not in pos]
    if missing:
        raise DataError(
            f"{where}relabelled states of {len(missing)} events that are not this run's training events "
            f"(the first: {missing[0]})"
        )
    idx = torch.tensor([pos[n] for n in record["parents"]], dtype=torch.long)
    t0 = record["t0"].long()
    if bool((train.length[idx] - t0 < 2).any()):
        raise DataError(f"{where}a start step lies past its training event's end")
    return restarted(train, idx, t0, record["v0"], record["gap0"], record["target_m"], a_init=record.get("a_init"))
