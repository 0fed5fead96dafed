"""Populations (rl/population.py, the Trainer): a member of a population is the same experiment as a
run alone, the members are independent, and a stopped population resumes exactly."""

import dataclasses
import math

import pytest
import torch
from conftest import typed_config

from eco_torchrl.data import build_splits
from eco_torchrl.report.training import write_curves
from eco_torchrl.rl.checkpoint import load_checkpoint
from eco_torchrl.rl.trainer import Member, Trainer

# small and quick: 8 slots per member, 4 updates per 80 frames, no validation before the end
FAST = [
    "data.n_events=40",
    "env.num_envs=8",
    "agent.frames_per_batch=80",
    "agent.updates_per_batch=4",
    "agent.batch_size=32",
    "agent.warmup_frames=160",
    "episodes=12",
    "eval_interval=1000",
    "logger=none",
    "logger.progress=false",
    "val_stress.n_per_family=0",
    "agent.compile=false",
    "threads=1",
]


def _cfg(*extra):
    return typed_config("config", [*FAST, *extra])


def _population(tmp_path, seeds, w_fuel, name, *extra):
    cfg = _cfg(*extra)
    members = []
    for i, (s, w) in enumerate(zip(seeds, w_fuel)):
        d = tmp_path / name / str(i)
        d.mkdir(parents=True)
        reward = dataclasses.replace(cfg.reward, w_fuel=w)
        config = {**dataclasses.asdict(cfg), "seed": s, "reward": dataclasses.asdict(reward)}  # as run_population's
        members.append(Member(s, reward, d, config))
    tr = Trainer(
        cfg, build_splits(cfg.data), tmp_path / name, members=members if len(members) > 1 else None, curves=write_curves
    )
    if len(members) == 1:  # a run alone: its own config and run dir
        tr.members[0] = dataclasses.replace(tr.members[0], run_dir=members[0].run_dir)
    return tr


def _loss_state(run_dir):
    s = load_checkpoint(run_dir / "last.pt")
    return s["loss"], s["progress"]


def _alone(tmp_path, seed, w, name, *extra):
    cfg = _cfg(f"seed={seed}", f"reward.w_fuel={w}", *extra)
    d = tmp_path / name
    d.mkdir()
    tr = Trainer(cfg, build_splits(cfg.data), d, curves=write_curves)
    tr.train(progress_bar=False)
    return d


def _close(a: dict, b: dict):
    for k, v in a.items():
        if torch.is_tensor(v) and v.is_floating_point():
            assert torch.allclose(v, b[k], rtol=1e-4, atol=1e-5), k  # float tolerance: batched kernels


@pytest.mark.slow
def test_a_member_is_the_same_run_as_alone_and_members_are_independent(tmp_path):
    """Member 2 of a population of 4 (seed 7, w_fuel 2) ends with the networks, target networks and
    progress of the same run alone, to float tolerance, over its whole training (> 100 updates; the
    members differ in seed and w_fuel). Changing member 0's seed and member 3's weight leaves members 1
    and 2 unchanged."""
    pop = _population(tmp_path, [5, 6, 7, 8], [1.0, 0.5, 2.0, 4.0], "a")
    pop.train(progress_bar=False)
    alone = _alone(tmp_path, 7, 2.0, "alone")
    (la, pa), (lm, pm) = _loss_state(alone), _loss_state(tmp_path / "a" / "2")
    assert pm["updates"] == pa["updates"] >= 100 and pm["episodes"] == pa["episodes"]
    assert [e[:2] for e in pm["episode_log"]] == [e[:2] for e in pa["episode_log"]]
    _close(la, lm)
    other = _population(tmp_path, [9, 6, 7, 8], [1.0, 0.5, 2.0, 0.0], "b")
    other.train(progress_bar=False)
    for m in ("1", "2"):
        _close(_loss_state(tmp_path / "a" / m)[0], _loss_state(tmp_path / "b" / m)[0])
    l0a, l0b = _loss_state(tmp_path / "a" / "0")[0], _loss_state(tmp_path / "b" / "0")[0]
    key = next(k for k in l0a if k.endswith("weight"))
    assert not torch.allclose(l0a[key], l0b[key])  # member 0 did change


@pytest.mark.slow
def test_a_member_with_a_noisy_preview_is_the_same_run_as_alone(tmp_path):
    """With a V2V preview whose forecast error is correlated in time (env.preview_noise, preview_noise_corr_s),
    a member still ends with its lone run's networks and episodes: each replica draws its own errors."""
    noisy = ("env.obs=[v,gap,rel,lead_preview]", "env.preview_s=2", "env.preview_points=2",
             "env.preview_noise=0.5", "env.preview_noise_corr_s=1.5")  # fmt: skip
    pop = _population(tmp_path, [5, 7], [1.0, 2.0], "a", *noisy)
    pop.train(progress_bar=False)
    alone = _alone(tmp_path, 7, 2.0, "alone", *noisy)
    (la, pa), (lm, pm) = _loss_state(alone), _loss_state(tmp_path / "a" / "1")
    assert pm["updates"] == pa["updates"] >= 100 and [e[:2] for e in pm["episode_log"]] == [
        e[:2] for e in pa["episode_log"]
    ]
    _close(la, lm)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ddpg", "sac"])
def test_a_stopped_population_resumes_exactly(tmp_path, algo):
    """A stop (what SIGTERM asks) at a batch boundary saves the population's last.pt (every member, the
    buffer, the episodes in flight, every stream, the SAC family's temperature of each member); a new
    trainer resumed from it ends where the run that was never stopped ends."""
    extra = (f"agent={algo}",)
    full = _population(tmp_path, [5, 6], [1.0, 2.0], "full", *extra)
    full.train(progress_bar=False)
    part = _population(tmp_path, [5, 6], [1.0, 2.0], "part", *extra)
    n = {"batches": 0}
    real = part._ask_validation

    def stop_after_a_few():
        real()
        n["batches"] += 1
        if n["batches"] == 12:
            part.stop_requested = True

    part._ask_validation = stop_after_a_few
    part.train(progress_bar=False)
    assert n["batches"] == 12 and (tmp_path / "part" / "last.pt").is_file()
    again = _population(tmp_path, [5, 6], [1.0, 2.0], "part2", *extra)
    again.members = [dataclasses.replace(m, run_dir=tmp_path / "part" / str(i)) for i, m in enumerate(again.members)]
    again.run_dir = again.checkpointer.run_dir = tmp_path / "part"
    again.load(tmp_path / "part" / "last.pt")
    again.train(progress_bar=False)
    for m in ("0", "1"):
        lf, pf = _loss_state(tmp_path / "full" / m)
        lp, pp = _loss_state(tmp_path / "part" / m)
        assert pf["updates"] == pp["updates"] and pf["episodes"] == pp["episodes"]
        _close(lf, lp)


def test_crossq_populations_are_refused(tmp_path):
    with pytest.raises(ValueError, match="batch-renormalised critics"):
        _population(tmp_path, [5, 6], [1.0, 2.0], "crossq", "agent=crossq")


def test_launcher_groups_jobs_that_differ_in_seed_and_reward_weights_only():
    """The population launcher's grouping: jobs of one config apart from seed and reward weights share a
    group (split at max_size); another agent or network width is a group of its own; an algorithm that
    cannot form populations (CrossQ) runs alone."""
    from eco_torchrl.apps.config import compose
    from eco_torchrl.apps.train import population_key
    from hydra_plugins.eco_torchrl_population.population_launcher import group_jobs

    jobs = [
        ["seed=0"],
        ["seed=1", "reward.w_fuel=2"],
        ["reward.w_jerk=0"],
        ["agent=td3"],
        ["agent=td3", "seed=4"],
        ["agent.actor_hidden=[32,32]"],
        ["seed=2", "reward.w_ttc=4", "reward.w_headway=0"],
        ["data.split_seed=3"],
        ["agent=sac", "seed=0"],
        ["agent=sac", "seed=1"],
        ["agent=crossq", "seed=0"],
        ["agent=crossq", "seed=1"],
    ]
    keys = [population_key(compose("config", j)) for j in jobs]
    assert group_jobs(keys, 16) == [[0, 1, 2, 6], [3, 4], [5], [7], [8, 9], [10], [11]]  # CrossQ runs alone
    assert group_jobs(keys, 3) == [[0, 1, 2], [6], [3, 4], [5], [7], [8, 9], [10], [11]]
    with pytest.raises(ValueError):
        group_jobs(keys, 0)


def test_device_key(tmp_path, capsys):
    """device=cpu|cuda|auto: auto is the cpu on a machine without a GPU (and trains there, the env, buffer
    and networks on it); cuda without one is a clear error; anything else is refused by the config check."""
    from eco_torchrl.rl.builders import DeviceError, resolve_device

    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(DeviceError, match="no GPU"):
            resolve_device("cuda")
    with pytest.raises(SystemExit) as e:  # the apps' one error line and exit 2
        _cfg("device=tpu")
    assert "device: must be one of cpu, cuda, auto, got 'tpu'" in str(e.value.args) + capsys.readouterr().err
    tr = _population(tmp_path, [5], [1.0], "auto", "device=auto", "episodes=2")
    assert tr.device == resolve_device("auto") and tr.base_env.device.type == tr.device
    assert next(tr.agent.actor.parameters()).device.type == tr.device
    tr.train(progress_bar=False)
    assert (tmp_path / "auto" / "0" / "best.pt").is_file()


@pytest.mark.parametrize("algo", ["td3"])
def test_a_td3_population_trains_and_its_members_are_runs(tmp_path, algo):
    """TD3's twin critics are stacked [2, P, ...]: the member axis is the second; a population of 2 trains,
    clips per member, and each member's best.pt loads as a lone policy."""
    from eco_torchrl.rl.policy import load_policy

    pop = _population(tmp_path, [5, 6], [1.0, 2.0], "td3", f"agent={algo}", "episodes=4")
    w = pop.agent.loss.qvalue_network_params.flatten_keys(".")
    assert all(v.shape[:2] == (2, 2) for v in w.values() if v.requires_grad)
    pop.train(progress_bar=False)
    for m in ("0", "1"):
        policy, trained = load_policy(tmp_path / "td3" / m)
        assert (
            trained.agent.algo == algo and load_checkpoint(tmp_path / "td3" / m / "last.pt")["progress"]["updates"] > 0
        )


def _rows_close(a: dict, b: dict):
    assert a["rows"]["ecofollower"].keys() == b["rows"]["ecofollower"].keys()
    for s, ra in a["rows"]["ecofollower"].items():
        for k, v in ra.items():
            w = b["rows"]["ecofollower"][s][k]
            if isinstance(v, float) and math.isfinite(v):
                assert w == pytest.approx(v, rel=1e-4, abs=1e-6), (
                    s,
                    k,
                )  # float32 networks stacked vs alone: vmap reorders the matmuls' sums, the rollouts pass it on
            else:
                assert w == v, (s, k)


@pytest.mark.slow
def test_members_generalization_reports_are_made_in_one_batch_and_equal_each_alone(tmp_path):
    """The generalization blocks of a population's members (one env batch per set, IDM once) are each
    member's block alone (``evaluate.py generalization=true checkpoint=<member>``), to float rounding; the
    IDM rows are the same for both; policies that cannot share a batch are refused, naming the file."""
    from eco_torchrl.apps.evaluate import generalization, member_generalization
    from eco_torchrl.rl.checkpoint import TrainingError
    from eco_torchrl.rl.policy import load_policies

    pop = _population(tmp_path, [5, 6], [1.0, 4.0], "g", "episodes=4")
    pop.train(progress_bar=False)
    cfg = dataclasses.replace(
        pop.cfg,
        generalization_suite=dataclasses.replace(
            pop.cfg.generalization_suite, n_per_family=6, families=["hard_brake", "cut_in"], synthetic=False
        ),
    )
    splits = build_splits(cfg.data)
    dirs = [tmp_path / "g" / m for m in ("0", "1")]
    # (each member under its own reward; the rows are of the motion only, so alone, with cfg.reward, they agree)
    together = member_generalization(cfg, dirs, [m.reward for m in pop.members], "synthetic test", splits.test)
    for d, b in zip(dirs, together):
        alone = generalization(cfg, d, "synthetic test", splits.test)
        _rows_close(alone, b)
        assert b["rows"]["idm"] == alone["rows"]["idm"] and b["meets_goals"] == alone["meets_goals"]
    assert together[0]["rows"]["ecofollower"] != together[1]["rows"]["ecofollower"]  # two policies, two rows
    other = _alone(tmp_path, 5, 1.0, "wide", "agent.actor_hidden=[16,16]", "episodes=2")
    with pytest.raises(TrainingError, match="wide"):
        load_policies([dirs[0], other])


@pytest.mark.slow
def test_the_population_launcher_writes_each_members_run_dir_as_a_run_alone(tmp_path):
    """``train.py -m ... hydra/launcher=population``: one population of 2, each job's run dir has the test
    rows of its own best.pt exactly as ``evaluate.py`` gives them (the humans and IDM driven once for both)
    and its generalization block (both members in one batch) equal to its block alone to float rounding;
    the group's last.pt and buffer are gone once it finished."""
    import json

    from conftest import run_app
    from omegaconf import OmegaConf

    from eco_torchrl.apps.evaluate import compare_models, generalization
    from eco_torchrl.apps.figures import typed_saved

    sweep = tmp_path / "sweep"
    gen_suite = [
        "generalization_suite.n_per_family=4",
        "generalization_suite.families=[hard_brake]",
        "generalization_suite.synthetic=false",
    ]
    assert (
        run_app(
            "train.py",
            "-m",
            *FAST,
            "episodes=4",
            *gen_suite,
            "seed=5",
            "reward.w_fuel=1,4",
            "hydra/launcher=population",
            f"hydra.sweep.dir={sweep}",
        )
        == 0
    )
    group = sweep / "population_0"
    assert group.is_dir() and not (group / "last.pt").exists() and not any(group.glob("replay_buffer*"))
    runs = sorted(p for p in sweep.iterdir() if p.name.isdigit())
    assert len(runs) == 2
    blocks = []
    for run in runs:
        m = json.loads((run / "metrics.json").read_text())
        cfg = typed_saved(OmegaConf.load(run / "config.yaml"))
        splits = build_splits(cfg.data)
        alone = compare_models(cfg, splits, splits.test, ["human", "idm"], run / "best.pt")
        assert m["models"] == json.loads(json.dumps(alone["models"]))  # exactly
        _rows_close(generalization(cfg, run / "best.pt", "synthetic test", splits.test), m["generalization"])
        timing = json.loads((run / "timing.json").read_text())
        assert timing["population"] == 2 and timing["final_evaluation"] > 0
        blocks.append(m["generalization"]["rows"])
    assert blocks[0]["idm"] == blocks[1]["idm"] and blocks[0]["ecofollower"] != blocks[1]["ecofollower"]
    assert json.loads((runs[0] / "timing.json").read_text()) == json.loads((runs[1] / "timing.json").read_text())


@pytest.mark.slow
def test_bench_population_prints_its_ratios_last(capsys):
    """``python -m eco_torchrl.bench population``, shortened: a population of 2 against one member alone, the
    training and the generalization reports timed in the same run; the issue's ratio is the last line."""
    from eco_torchrl.bench import bench_population

    r = bench_population(
        [
            *FAST,
            "episodes=4",
            "generalization_suite.n_per_family=4",
            "generalization_suite.families=[hard_brake]",
            "generalization_suite.synthetic=false",
            "--members",
            "2",
        ]
    )
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1] == f"sweep throughput vs separate runs: {r['ratio']:.2f}" and r["ratio"] > 0
    assert lines[-2] == f"generalization reports vs one after another: {r['generalization_ratio']:.2f}"
    assert r["rows"][2]["updates"] == r["rows"][1]["updates"] > 0
    # the updates' bound from their matrix products, measured in the same run (a share of each update's wall)
    assert any(line.startswith("one update: a member alone") for line in lines) and r["matmul_bound"] > 0
    assert all(0 < r["rows"][n]["matmul_ms"] < r["rows"][n]["update_ms"] for n in (1, 2))


@pytest.mark.parametrize("members", [1, 3])
def test_the_losses_member_major_flat_batch_is_each_members_own(members):
    """The losses get a batch [P, n] flat and member-major (``member_batch``): the stacked networks give
    each member's rows its own parameters, as on the [P, n] batch and as member p's network alone."""
    from tensordict import TensorDict

    from eco_torchrl.rl.population import StackedMLP, member_batch

    torch.manual_seed(0)
    net = StackedMLP(members, 4, 2, [8, 8])
    for p in range(members):
        net.init_member_(p)
    x = torch.randn(members, 5, 4)
    flat = member_batch(TensorDict({"x": x}, [members, 5]))["x"]
    assert flat.shape == (members * 5, 4)
    assert torch.allclose(net(flat).reshape(members, 5, 2), net(x))
    for p in range(members):
        alone = StackedMLP(1, 4, 2, [8, 8])
        alone.load_state_dict({k: v[p : p + 1] for k, v in net.state_dict().items()})
        assert torch.allclose(net(flat).reshape(members, 5, 2)[p], alone(x[p]), atol=1e-6)


def test_a_members_policy_runs_as_its_plan_to_the_bit():
    """The exported policy of 3 stacked members (the gap range, the normalisation, the stacked MLP, the tanh
    bound) behind the safety filter, beside IDM in one batch: its ``tensor_plan`` over a dict writes what the
    TensorDict modules write (``CarFollowingEnv.drive`` steps every evaluation through the plan)."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from eco_torchrl.env import idm_policy
    from eco_torchrl.env.plan import tensor_plan
    from eco_torchrl.env.rollout import ReplicaPolicies
    from eco_torchrl.env.safety import with_safety_filter
    from eco_torchrl.params import SafetyParams
    from eco_torchrl.rl.builders import action_spec_of, make_actor, make_policy

    cfg = typed_config("config", ["logger=none"])
    torch.manual_seed(0)
    actor = make_actor(cfg.agent, 3, action_spec_of(cfg.env), 3)
    for m in actor.modules():  # (built empty: each member initialised as a lone network)
        for p in range(3) if hasattr(m, "init_member_") else ():
            m.init_member_(p)
    net = make_policy(actor, torch.tensor([10.0, 20.0, 0.0]), torch.tensor([5.0, 15.0, 2.0]), 60.0, members=3)
    policy = with_safety_filter(ReplicaPolicies([(idm_policy(key="state"), 1), (net, 3)]), SafetyParams(), cfg.env)
    n = 4 * 7
    g = torch.Generator().manual_seed(3)
    state = torch.stack(
        [torch.rand(n, generator=g) * 30, torch.rand(n, generator=g) * 120 - 2, torch.randn(n, generator=g) * 3], -1
    )
    entries = {"observation": state.clone(), "state": state}
    plan = tensor_plan(policy)
    assert plan is not None
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        want = policy(TensorDict(dict(entries), [n]))
        got = dict(entries)
        plan(got)
    assert set(got) == set(want.keys())
    assert want["shield_active"].any()
    for k in got:
        assert torch.equal(got[k], want[k]), k
    assert tensor_plan(torch.nn.Sequential()) is None  # (a module it does not know: no plan, run as it is)


@pytest.mark.slow
def test_bench_train_update_only_prints_the_two_ratios_last(capsys):
    """``python -m eco_torchrl.bench train --update-only``: the project's update against plain torch, eager and
    compiled whole, measured in this run; no training command after it."""
    from eco_torchrl.bench import bench_train

    r = bench_train(["--update-only", *FAST])
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1] == f"update throughput vs plain torch: {r['ratio']:.2f} (goal >= 1.5)"
    assert lines[-2] == f"update throughput vs plain torch compiled whole: {r['ratio_vs_compiled']:.2f} (goal >= 0.9)"
    assert "train_wall_s" not in r and not any(line.startswith("training run") for line in lines)
    assert r["updates_per_s"] > 0 and len(r["round_ratios"]) == 15
