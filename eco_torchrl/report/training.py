"""A training run's curves in its run dir: ``episodes.csv``, ``validation.json`` and ``training_curve.png``
(the paper's Fig. 3). The training apps hand ``write_curves`` to the trainer (``Trainer(curves=...)``),
which calls it after every validation of a member (the figure once the member is done: the files hold
its data at every validation) and when a run stops."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np


def write_curves(run_dir: Path, progress, plot: bool = True) -> None:
    """episodes.csv and validation.json of a member's ``progress`` (``rl.progress.Progress``), and with ``plot``
    training_curve.png."""
    run_dir = Path(run_dir)
    with open(run_dir / "episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "frames", "reward_per_step", "length", "collision"])
        w.writerows(progress.episode_log)
    (run_dir / "validation.json").write_text(json.dumps(progress.val_log, indent=2))
    if plot:
        plot_training_curve(progress.episode_log, run_dir / "training_curve.png")


def plot_training_curve(episode_log, path: Path, window: int = 50) -> None:
    """The paper's Fig. 3: rolling mean reward per step per episode, cumulative collisions."""
    import matplotlib  # lazy: matplotlib and its Agg backend only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib and its Agg backend only when a figure is drawn

    if not episode_log:
        return
    ep = np.array([e[0] for e in episode_log])
    r = np.array([e[2] for e in episode_log])
    c = np.cumsum([e[4] for e in episode_log])
    k = min(window, len(r))
    roll = np.convolve(r, np.ones(k) / k, mode="valid")
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(ep, r, color="0.8", lw=0.5, label="per episode")
    ax.plot(ep[k - 1 :], roll, color="C0", label=f"rolling mean ({k})")
    ax.set_xlabel("episode")
    ax.set_ylabel("mean reward per step")
    ax2 = ax.twinx()
    ax2.plot(ep, c, color="C3", label="cumulative collisions")
    ax2.set_ylabel("cumulative collisions", color="C3")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
