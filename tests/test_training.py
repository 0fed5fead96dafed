"""End-to-end training on the synthetic events through the real code path (train.py, evaluate.py)."""

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
import torch
from conftest import FAST, NO_GEN, ROOT, run_app, typed_config
from conftest import resume as _resume
from conftest import train as _train


@pytest.fixture
def run(trained_run):
    """The session's one finished FAST run (conftest.trained_run): read it, copy it to change it."""
    return trained_run


@pytest.mark.slow
def test_train_writes_outputs(run):
    d, p = run
    for f in (
        "metrics.json",
        "table.md",
        "training_curve.png",
        "best.pt",
        "last.pt",
        "episodes.csv",
        "config.yaml",
        "validation.json",
    ):
        assert (d / f).is_file(), f
    assert (d / "replay_buffer").is_dir()
    m = json.loads((d / "metrics.json").read_text())
    assert m["data"].startswith("synthetic") and "synthetic" in p.stdout
    assert set(m["models"]) == {"human", "idm", "ecofollower"}
    eco = m["models"]["ecofollower"]
    assert all(math.isfinite(eco[k]) for k in ("fuel_mean", "headway_median", "jerk_median", "fuel_per_km_ml"))
    assert m["training"]["episodes"] >= 40 and m["training"]["updates"] > 0
    assert len(m["training"]["validation"]) >= 2
    assert "ecofollower" in (d / "table.md").read_text()
    assert (d / "logs").is_dir()  # csv logger


@pytest.mark.slow
def test_checkpoint_has_finite_networks(run):
    d, _ = run
    s = torch.load(d / "last.pt", weights_only=True)
    assert all(torch.isfinite(v).all() for v in s["actor"].values())
    assert s["progress"]["frames"] > 0


@pytest.mark.slow
def test_checkpoints_are_plain_data(run):
    """weights_only=True loads them: tensors, dicts, lists, strings, numbers only (numpy RNG state included)."""
    d, _ = run
    for f in ("last.pt", "best.pt"):
        s = torch.load(d / f, weights_only=True)
        assert isinstance(s["config"], dict) and s["config"]["episodes"] == 40
        assert isinstance(s["rng"]["numpy"]["keys"], torch.Tensor)
    bfiles = [f for f in (d / "replay_buffer").rglob("*") if f.is_file()]
    assert bfiles and all(f.suffix in (".json", ".memmap") for f in bfiles), bfiles  # no pickle


class _Evil:
    """Unpickling it creates the file ``marker`` (what a hostile checkpoint could do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.mark.slow
def test_pickled_checkpoint_is_refused(run, tmp_path, capsys):
    from eco_torchrl.rl.checkpoint import TrainingError, check_buffer_dir
    from eco_torchrl.rl.policy import load_policy

    d, _ = run
    marker = tmp_path / "code_ran"
    s = torch.load(d / "best.pt", weights_only=True)
    s["extra"] = _Evil(marker)
    bad = tmp_path / "bad.pt"
    torch.save(s, bad)
    with pytest.raises(TrainingError, match="bad.pt: refused: the checkpoint holds pickled objects"):
        load_policy(bad)
    assert run_app("evaluate.py", f"checkpoint={bad}", "data.n_events=20", f"hydra.run.dir={tmp_path / 'ev'}") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {bad}: refused") and "open" in err[0]
    assert not marker.exists()
    # the replay buffer: only .json/.memmap, or TorchRL's empty prefetch state (older runs)
    buf = tmp_path / "replay_buffer"
    (buf / "storage").mkdir(parents=True)
    (buf / "storage" / "meta.json").write_text("{}")
    with open(buf / "prefetch.pkl", "wb") as f:
        import pickle

        pickle.dump({"version": 1, "capacity": 0, "queue": ()}, f)
    check_buffer_dir(buf)
    with open(buf / "prefetch.pkl", "wb") as f:
        pickle.dump({"version": 1, "queue": [_Evil(marker)]}, f)
    with pytest.raises(TrainingError, match="prefetch.pkl: refused"):
        check_buffer_dir(buf)
    (buf / "prefetch.pkl").unlink()
    (buf / "storage" / "other.pickle").write_bytes(b"x")
    with pytest.raises(TrainingError, match="other.pickle: refused"):
        check_buffer_dir(buf)
    assert not marker.exists()


def test_a_kill_anywhere_in_a_buffer_save_leaves_a_whole_dump(tmp_path, monkeypatch):
    """``Checkpointer.save`` puts the new replay-buffer dump in place by renames only, so a kill at any
    point (simulated: ``os.replace`` fails at its k-th call) leaves a whole dump that ``load`` reads,
    the old one or the new one, never a half-deleted directory (what a SIGKILL inside a recursive
    delete left once: a ``replay_buffer/`` without its metadata)."""
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    from eco_torchrl.rl import checkpoint as ck

    def buffer(fill=None):
        rb = ReplayBuffer(storage=LazyTensorStorage(16))
        if fill is not None:
            rb.extend(TensorDict({"x": torch.full((4,), float(fill))}, batch_size=[4]))
        return rb

    class Saver(ck.Checkpointer):
        def state(self, progress, rollout=None):
            return {"config": {}, "progress": progress}

    Saver(tmp_path, None, buffer(1), None, {}).save("last", {"n": 1}, with_buffer=True)
    real = os.replace
    for k in (1, 2, 3):  # the old dump moved aside, the new one moved in, last.pt moved in

        def killed(a, b, calls=[], k=k):  # noqa: B006 (the calls of this k, one list per definition)
            calls.append(a)
            if len(calls) == k:
                raise KeyboardInterrupt("killed")
            return real(a, b)

        monkeypatch.setattr(ck.os, "replace", killed)
        with pytest.raises(KeyboardInterrupt):
            Saver(tmp_path, None, buffer(2), None, {}).save("last", {"n": 2}, with_buffer=True)
        monkeypatch.setattr(ck.os, "replace", real)
        d = ck.buffer_dir(tmp_path)
        rb = buffer()
        rb.loads(d)
        assert len(rb) == 4 and rb[:]["x"].unique().tolist() == [1.0 if k < 3 else 2.0], (k, d)
        Saver(tmp_path, None, buffer(1), None, {}).save("last", {"n": 1}, with_buffer=True)  # the next try: whole again
        assert ck.buffer_dir(tmp_path) == tmp_path / ck.BUFFER_DIR
        assert not (tmp_path / (ck.BUFFER_DIR + ".old")).exists()
    (tmp_path / ck.BUFFER_DIR / "buffer_metadata.json").unlink()
    with pytest.raises(ck.TrainingError, match="incomplete replay-buffer dump"):
        ck.buffer_dir(tmp_path)


@pytest.mark.slow
def test_same_seed_same_metrics(run, tmp_path):
    d, _ = run
    _train(tmp_path)
    a = json.loads((d / "metrics.json").read_text())
    b = json.loads((tmp_path / "metrics.json").read_text())
    assert a == b


@pytest.mark.slow
def test_resume_continues(run, tmp_path):
    d, _ = run
    r = tmp_path / "copy"
    shutil.copytree(d, r)
    p = _resume(r, "episodes=60", f"hydra.run.dir={tmp_path / 'hydra'}")
    assert "resuming" in p.stdout
    m = json.loads((r / "metrics.json").read_text())
    assert m["training"]["episodes"] >= 60
    first = json.loads((d / "metrics.json").read_text())["training"]
    assert m["training"]["frames"] > first["frames"] and m["training"]["updates"] > first["updates"]


@pytest.mark.slow
def test_resume_keeps_the_runs_budget_and_refuses_other_overrides(run, tmp_path, capsys):
    d, _ = run
    r = tmp_path / "copy"
    shutil.copytree(d, r)
    rc = run_app(
        "train.py", f"resume={r}", "data.n_events=80", "agent.lr_actor=0.1", f"hydra.run.dir={tmp_path / 'h0'}"
    )
    assert rc == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "error: resume: a resumed run keeps its own config; only episodes=N may be given with resume=, "
        "not data.n_events=80 agent.lr_actor=0.1"
    ]
    p = _resume(r, f"hydra.run.dir={tmp_path / 'hydra'}")  # no episodes=: the run's own 40, not the default 3000
    assert "episodes=40" in p.stdout
    m = json.loads((r / "metrics.json").read_text())
    assert m["training"]["episodes"] == json.loads((d / "metrics.json").read_text())["training"]["episodes"]


@pytest.mark.slow
def test_evaluate_checkpoint(run, tmp_path):
    """evaluate.py in this process (conftest.run_app), the checkpoint's test row under VT-Micro."""
    d, _ = run
    assert (
        run_app(
            "evaluate.py", f"checkpoint={d}", "data.n_events=80", "fuel_models=[vt_micro]", f"hydra.run.dir={tmp_path}"
        )
        == 0
    )
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert set(m["models"]) == {"human", "idm", "ecofollower"}
    # the same policy on the same events gives the training run's test row
    ref = json.loads((d / "metrics.json").read_text())["models"]["ecofollower"]
    assert m["models"]["ecofollower"]["fuel_mean"] == pytest.approx(
        ref["fuel_mean"], rel=1e-9
    )  # the same float32 policy on the same events and threads: bit-identical but for float64 sums


@pytest.mark.slow
def test_sigkill_loses_at_most_one_interval(tmp_path):
    d = tmp_path / "killed"
    env = dict(os.environ)
    proc = subprocess.Popen(
        [sys.executable, "train.py", *FAST, NO_GEN, "episodes=100000", "eval_interval=10", f"hydra.run.dir={d}"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        deadline = time.time() + 300
        while time.time() < deadline:
            if (d / "last.pt").is_file() and (d / "validation.json").is_file():
                if len(json.loads((d / "validation.json").read_text() or "[]")) >= 2:
                    break
            time.sleep(0.5)
        else:
            pytest.fail("no checkpoint written in time")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    s = torch.load(d / "last.pt", weights_only=True)
    done = s["progress"]["episodes"]
    assert done >= 10
    p = _resume(d, f"episodes={done + 10}", f"hydra.run.dir={tmp_path / 'hydra'}")
    m = json.loads((d / "metrics.json").read_text())
    assert m["training"]["episodes"] >= done + 10, p.stdout


def _sigterm_mid_run(run_dir, *extra):
    """Start the FAST run, SIGTERM it once its first validation has written last.pt, wait for its exit."""
    proc = subprocess.Popen(
        [sys.executable, "train.py", *FAST, f"hydra.run.dir={run_dir}", *extra],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.time() + 300
    while not (run_dir / "last.pt").is_file():
        assert proc.poll() is None and time.time() < deadline, "no checkpoint written in time"
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=300)
    return proc.returncode, out


@pytest.fixture(scope="session")
def stopped_run(tmp_path_factory):
    """The FAST run SIGTERMed once its first validation wrote last.pt (built once per session: copy it to
    resume it), with its exit code and output."""
    from conftest import built_once

    def build(d):
        rc, out = _sigterm_mid_run(d)
        return {"rc": rc, "out": out}

    d, r = built_once(tmp_path_factory, "stopped_run", build)
    return d, r["rc"], r["out"]


@pytest.mark.slow
def test_sigterm_saves_and_the_same_command_resumes_to_the_uninterrupted_result(run, stopped_run, tmp_path):
    """SIGTERM (what SLURM, Ray and submitit send) mid-run: last.pt at the end of the batch, exit 143; the
    same command started again in its run dir (a requeued job) resumes it, and the result equals the
    uninterrupted run's to the last digit (metrics.json, the validation log, the episode log)."""
    d, _ = run
    stopped, rc, out = stopped_run
    assert rc == 128 + signal.SIGTERM, out[-3000:]
    assert "SIGTERM" in out and "last.pt saved" in out and not (stopped / "metrics.json").exists()
    stopped_at = torch.load(stopped / "last.pt", weights_only=True)["progress"]["episodes"]
    assert 20 <= stopped_at < 40  # mid-run: after the first validation, before the budget
    k = shutil.copytree(stopped, tmp_path / "term")
    p = _train(k)  # the same command, the same run dir
    assert "resuming" in p.stdout
    assert json.loads((k / "metrics.json").read_text()) == json.loads((d / "metrics.json").read_text())
    assert (k / "episodes.csv").read_text() == (d / "episodes.csv").read_text()


@pytest.mark.slow
def test_a_last_pt_of_a_run_alone_before_populations_of_one_resumes_to_the_uninterrupted_result(
    run, stopped_run, tmp_path
):
    """A run alone used to draw its exploration, warm-up and replay indices from the global generator and to
    save it as ``rng["torch"]``, with one env generator state (a tensor), one ``next_event`` and no member
    list. Such a last.pt (made here from a new one) resumes to the result of the run never stopped."""
    d, _ = run
    stopped, rc, out = stopped_run
    assert rc == 128 + signal.SIGTERM, out[-3000:]
    k = shutil.copytree(stopped, tmp_path / "old")
    s = torch.load(k / "last.pt", weights_only=True)
    assert 20 <= s["progress"]["episodes"] < 40  # a run stopped mid-way, not one that went on to its end
    assert len(s["rng"]["streams"]) == 1 and len(s["rng"]["env"]) == 1 and len(s["members"]) == 1
    s["rng"]["torch"] = s["rng"].pop("streams")[0]  # the run's stream was the global generator
    s["rng"]["env"] = s["rng"]["env"][0]
    s["rollout"]["env"]["next_event"] = s["rollout"]["env"]["next_event"][0]
    del s["members"]
    torch.save(s, k / "last.pt")
    p = _train(k)
    assert "resuming" in p.stdout
    assert json.loads((k / "metrics.json").read_text()) == json.loads((d / "metrics.json").read_text())
    assert (k / "episodes.csv").read_text() == (d / "episodes.csv").read_text()


@pytest.mark.slow
def test_a_run_dir_of_another_unfinished_run_is_refused(run, tmp_path):
    d, _ = run
    r = tmp_path / "copy"
    shutil.copytree(d, r)
    (r / "metrics.json").unlink()  # an unfinished run of FAST
    p = _train(r, "seed=5", check=False)
    assert p.returncode == 2 and "holds an unfinished run of another config" in p.stderr


@pytest.mark.slow
def test_nan_stops_with_clear_error(tmp_path):
    from eco_torchrl.data import build_splits
    from eco_torchrl.rl.checkpoint import TrainingError
    from eco_torchrl.rl.trainer import Trainer

    cfg = typed_config("config", [*FAST, "logger=none"])
    tr = Trainer(cfg, build_splits(cfg.data), tmp_path)
    tr.train(progress_bar=False)
    assert (tmp_path / "last.pt").is_file()
    good = (tmp_path / "last.pt").read_bytes()
    a = tr.cfg.agent
    bad = tr.buffer.sample(a.batch_size * a.updates_per_batch)
    bad["next", "reward"] = torch.full_like(bad["next", "reward"], float("nan"))
    tr.buffer.sample = lambda *a, **k: bad
    with pytest.raises(TrainingError, match="non-finite loss at update .*last good checkpoint kept in"):
        tr.update_batch(tr.progress[0].frames)  # (the finite flag is read once, after the batch's updates)
    assert (tmp_path / "last.pt").read_bytes() == good


@pytest.mark.slow
def test_bad_config_is_rejected(tmp_path, capsys):
    """train.py (in this process: the config is refused before anything is imported or trained)."""
    assert run_app("train.py", *FAST, f"hydra.run.dir={tmp_path}", "agent.noise=brown") != 0
    assert "noise" in capsys.readouterr().err
    assert run_app("train.py", *FAST, f"hydra.run.dir={tmp_path}", "agent.nonsense=1") != 0
    assert "nonsense" in capsys.readouterr().err


def test_numpy_arrays_load_but_objects_do_not(tmp_path):
    """Checkpoints from before the RNG state became plain data hold numpy arrays: they still load
    (rebuilding an array runs no code of the file); any other object is refused."""
    import numpy as np

    from eco_torchrl.rl.checkpoint import TrainingError, load_checkpoint

    torch.save({"config": {"seed": 0}, "rng": {"numpy": np.random.get_state()}}, tmp_path / "old.pt")
    s = load_checkpoint(tmp_path / "old.pt")  # (migrated: numpy's state as the plain dict of rng_state)
    assert np.array_equal(s["rng"]["numpy"]["keys"].numpy(), np.random.get_state()[1].astype(np.int64))
    torch.save({"config": {"seed": 0}, "x": _Evil(tmp_path / "ran")}, tmp_path / "evil.pt")
    with pytest.raises(TrainingError, match="evil.pt: refused"):
        load_checkpoint(tmp_path / "evil.pt")
    assert not (tmp_path / "ran").exists()
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(TrainingError, match="not an eco_torchrl checkpoint"):
        load_checkpoint(tmp_path / "list.pt")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(TrainingError, match="junk.pt: unreadable checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")


def test_validation_score_counts_stalls_like_collisions():
    from eco_torchrl.rl.validator import validation_score

    m = {"reward_per_step": 0.4, "collisions": 0, "distance_gap_vs_human_pct": 0.0}
    assert validation_score(m) == pytest.approx(0.4)
    assert validation_score({**m, "stalled_events": 1}) == pytest.approx(0.4 - 100)
    assert validation_score({**m, "stress_stalled": 2, "stress_avoidable_collisions": 1}, 1.0, 10.0) == pytest.approx(
        0.4 - 30
    )


@pytest.mark.slow
def test_validation_stress_scenarios_are_in_every_validation_row(tmp_path):
    _train(
        tmp_path,
        NO_GEN,
        "episodes=20",
        "val_stress.n_per_family=2",
        "val_stress.max_s=20",
        "reward.w_far=1",
        "env.far_start_prob=0.5",
    )
    rows = json.loads((tmp_path / "validation.json").read_text())
    assert rows and all("stress_stalled" in r and "stalled_events" in r for r in rows)
    fams = rows[0]["stress_stalled_by_family"]
    assert sum(fams.values()) == rows[0]["stress_stalled"] and "pull_away" in fams
    by = rows[0]["stress_by_family"]  # each family's row, beside IDM's on the same validation scenarios
    assert set(by) == set(fams) and all(r["fuel_per_km_vs_idm"] > 0 and "emergency_brake_idm" in r for r in by.values())


@pytest.mark.slow
def test_checkpoint_carries_its_gap_range(run, tmp_path):
    """The exported policy caps the observed gap at the checkpoint's agent.obs_gap_max (the critic and
    actor were trained so); a checkpoint from before the key loads without a cap."""
    from tensordict import TensorDict

    from eco_torchrl.rl.builders import GapRange, observe
    from eco_torchrl.rl.policy import load_policy

    d, _ = run
    policy, tcfg = load_policy(d)
    assert float(tcfg.agent.obs_gap_max) == 100.0
    assert isinstance(policy.module[0], GapRange) and policy.module[0].gap_max == 100.0
    x = torch.tensor([[5.0, 150.0, 3.0], [5.0, 100.0, 3.0], [5.0, 40.0, 3.0]])
    assert torch.equal(observe(x, 100.0), torch.tensor([[5.0, 100.0, 3.0], [5.0, 100.0, 3.0], [5.0, 40.0, 3.0]]))
    a = policy(TensorDict({"observation": x}, [3])).get("action")
    assert a[0] == a[1] and a[1] != a[2]  # beyond the range every gap looks the same
    s = torch.load(d / "best.pt", weights_only=True)
    del s["config"]["agent"]["obs_gap_max"]
    torch.save(s, tmp_path / "old.pt")
    old, _ = load_policy(tmp_path / "old.pt")
    assert not any(isinstance(m, GapRange) for m in old.module)
    b = old(TensorDict({"observation": x}, [3])).get("action")
    assert b[0] != b[1]


@pytest.mark.slow
def test_every_training_run_reports_its_generalization(run):
    d, _ = run
    g = json.loads((d / "metrics.json").read_text())["generalization"]
    assert set(g["rows"]) == {"idm", "ecofollower"} and g["seed"] == 0
    assert set(g["rows"]["ecofollower"]) == {"hard_brake", "cut_in", "stress (all)", "synthetic test"}
    r = g["rows"]["ecofollower"]["hard_brake"]
    assert r["fuel_per_km_vs_idm"] == pytest.approx(
        r["fuel_per_km_ml"] / g["rows"]["idm"]["hard_brake"]["fuel_per_km_ml"]
    )
    assert "Generalization:" in (d / "table.md").read_text()


@pytest.mark.slow
def test_a_richer_observation_trains_and_its_checkpoint_carries_it(tmp_path):
    """env.obs with the last and the leader's acceleration and a 2 s preview of the leader: the checkpoint
    carries it, load_policy builds the wider actor, and every evaluation (here evaluate.py, whose own env.obs
    is the default) drives it in an env that observes what it was trained on. A checkpoint from before
    env.obs (its env config without the key) is the 3-feature policy it always was."""
    from eco_torchrl.physics.observation import ObsSpec
    from eco_torchrl.rl.policy import load_policy

    _train(
        tmp_path / "rich",
        NO_GEN,
        "env.obs=[v,gap,rel,accel,lead_accel,lead_preview]",
        "env.preview_s=2",
        "env.preview_points=4",
        "data.mixture=[{kind: data, weight: 0.5}, "
        "{kind: stress, weight: 0.5, n: 4, families: [stop_and_go, cut_in], max_s: 20, seed: 2000}]",
    )
    policy, trained = load_policy(tmp_path / "rich")
    assert trained.env.obs == ["v", "gap", "rel", "accel", "lead_accel", "lead_preview"]
    assert policy.obs_spec == ObsSpec(("v", "gap", "rel", "accel", "lead_accel", "lead_preview"), 5, 2.0, 4)
    m = json.loads((tmp_path / "rich" / "metrics.json").read_text())
    assert "stress(stop_and_go+cut_in" in m["training"]["mixture"]
    assert (
        run_app(
            "evaluate.py",
            "policy=checkpoint",
            f"checkpoint={tmp_path / 'rich'}",
            "data.n_events=80",
            f"hydra.run.dir={tmp_path / 'ev'}",
        )
        == 0
    )
    ev = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert ev["models"]["ecofollower"]["fuel_mean"] == pytest.approx(
        m["models"]["ecofollower"]["fuel_mean"], rel=1e-6
    )  # evaluate.py's threads (torch default) vs train.py's: float32 reductions reordered


@pytest.mark.slow
def test_a_checkpoint_from_before_the_observation_key_loads_as_the_3_feature_policy(run, tmp_path):
    from eco_torchrl.data import generate_synthetic
    from eco_torchrl.env.rollout import evaluate_policy
    from eco_torchrl.physics.observation import ObsSpec
    from eco_torchrl.rl.policy import load_policy

    d, _ = run
    s = torch.load(d / "best.pt", weights_only=True)
    for k in ("obs", "obs_past"):
        del s["config"]["env"][k]
    torch.save(s, tmp_path / "old.pt")
    new, _ = load_policy(d)
    old, trained = load_policy(tmp_path / "old.pt")
    assert old.obs_spec == ObsSpec(("v", "gap", "rel"), 5) and trained.env.obs == ["v", "gap", "rel"]
    es = generate_synthetic(12, 5)
    a, b = (evaluate_policy(p, es, trained.env) for p in (new, old))
    assert all(torch.equal(a[k], b[k]) for k in ("v", "gap", "accel"))


@pytest.mark.slow
def test_a_checkpoint_of_an_earlier_release_is_migrated_in_one_place(run, tmp_path, capsys):
    """rl/checkpoint.py: migrate: a 0.3 checkpoint (agent.critic_obs in its config, one replica's event
    generator as a single state, no members' streams) loads in the current format; one trained with
    critic-only inputs on still gives its policy, and refuses a resume with one line."""
    from eco_torchrl.rl.checkpoint import load_checkpoint, migrate
    from eco_torchrl.rl.policy import load_policy

    d, _ = run
    s = torch.load(d / "last.pt", weights_only=True)
    s["config"]["agent"]["critic_obs"] = []
    s["config"]["agent"]["demo_extra"] = []  # (0.4: more oracle runs as demonstrations)
    s["rng"]["env"] = s["rng"]["env"][0]
    s["rng"].pop("streams")
    s.pop("members")
    m = migrate(s)
    assert "critic_obs" not in m["config"]["agent"] and "demo_extra" not in m["config"]["agent"]
    assert "retired" not in m
    assert isinstance(m["rng"]["env"], list) and torch.equal(m["rng"]["streams"][0], m["rng"]["torch"])
    old = tmp_path / "old"
    shutil.copytree(d, old, ignore=shutil.ignore_patterns("wandb", "logs"))
    s = torch.load(d / "last.pt", weights_only=True)
    s["config"]["agent"]["critic_obs"] = ["lead_preview"]
    s["config"]["agent"]["demo_extra"] = ["outputs/oracle/relabel"]
    torch.save(s, old / "last.pt")
    want = {"agent.critic_obs": ["lead_preview"], "agent.demo_extra": ["outputs/oracle/relabel"]}
    assert load_checkpoint(old / "last.pt")["retired"] == want
    load_policy(old / "last.pt")  # the actor never saw the critic's features: it evaluates as before
    capsys.readouterr()
    assert run_app("train.py", f"resume={old}") == 2
    err = capsys.readouterr().err
    assert (
        "trained with agent.critic_obs=['lead_preview'], agent.demo_extra=['outputs/oracle/relabel'], retired since"
        in err
    )
    assert "Traceback" not in err and err.count("\n") == 1
