"""The training engine: DDPG / TD3 / SAC through one Trainer (train, resume, evaluate), the
exploration noise in the config's units, the Polyak update, the compiled loss, the learning-rate
schedule and early stopping."""

import json
import math
import shutil

import pytest
import torch
from conftest import FAST, NO_GEN, run_app, typed_config
from conftest import resume as _resume
from conftest import train as _train
from omegaconf import OmegaConf


def _agent_cfg(**kw):
    from eco_torchrl.params import AgentConfig

    return OmegaConf.merge(OmegaConf.structured(AgentConfig), kw)


# ------------------------------------------------------------------ exploration noise
def test_ou_noise_has_the_configured_spread_and_correlation_time():
    """sigma_init is the stationary std (m/s^2) and ou_corr_time the correlation time (s) of the
    noise TorchRL's OU module really adds; ou_spread gives its std k steps after an episode start."""
    from tensordict import TensorDict

    from eco_torchrl.rl.builders import action_spec_of, make_exploration, ou_spread

    torch.manual_seed(0)
    std, tau, dt, B = 0.5, 1.0, 0.1, 20000
    spec = action_spec_of(OmegaConf.create({"a_min": -100.0, "a_max": 100.0}))
    ou = make_exploration(_agent_cfg(sigma_init=std, sigma_end=std, ou_corr_time=tau), spec, 1, dt)
    td = TensorDict({"action": torch.zeros(B, 1), "is_init": torch.ones(B, 1, dtype=torch.bool)}, [B])
    xs = []
    for _ in range(80):
        td["action"] = torch.zeros(B, 1)
        td = ou(td)
        td["is_init"] = torch.zeros(B, 1, dtype=torch.bool)
        xs.append(td["action"].squeeze(-1).clone())
    assert float(xs[4].std()) == pytest.approx(
        ou_spread(std, tau, dt, 5), rel=0.03
    )  # 20,000 draws: the std's standard error is 0.5 %, this is 6 of them
    assert float(xs[-1].std()) == pytest.approx(std, rel=0.03)  # 8 correlation times: stationary
    rho = float(torch.corrcoef(torch.stack([xs[-2], xs[-1]]))[0, 1])
    assert rho == pytest.approx(
        math.exp(-dt / tau), abs=0.01
    )  # 20,000 draws: standard error (1 - rho^2)/sqrt(B) = 0.0013, this is 8 of them


def test_lr_schedules():
    from eco_torchrl.rl.builders import lr_factor

    assert lr_factor("constant", 0.7, 0.0) == 1.0
    assert lr_factor("linear", 0.0, 0.1) == 1.0 and lr_factor("linear", 1.0, 0.1) == pytest.approx(0.1)
    assert lr_factor("linear", 0.5, 0.0) == pytest.approx(0.5)
    assert lr_factor("cosine", 0.5, 0.0) == pytest.approx(0.5) and lr_factor("cosine", 1.0, 0.2) == pytest.approx(0.2)
    assert lr_factor("linear", 3.0, 0.0) == 0.0  # past the budget (a resumed, extended run)


# ------------------------------------------------------------------ the update
def _trainer(tmp_path, *extra):
    from eco_torchrl.data import build_splits
    from eco_torchrl.rl.trainer import Trainer

    cfg = typed_config("config", [*FAST, "logger=none", "data.n_events=40", *extra])
    return Trainer(cfg, build_splits(cfg.data), tmp_path)


def _fill(tr, batches=2):
    from eco_torchrl.rl.builders import make_collector

    it = iter(make_collector(tr.env, tr.collect_policy, tr.cfg.agent))
    for _ in range(batches):
        tr.buffer.extend(tr.replay_batch(next(it)))


def test_polyak_update_equals_torchrls_soft_update(tmp_path):
    from torchrl.objectives import SoftUpdate

    for algo in ("ddpg", "td3", "sac"):
        tr = _trainer(tmp_path, f"agent={algo}")
        loss = tr.agent.loss
        theirs = SoftUpdate(loss, eps=1.0 - tr.cfg.agent.tau)  # (its constructor copies sources into targets)
        with torch.no_grad():  # targets away from the sources
            for name in [n for n in loss._modules if n.startswith("target_")]:
                getattr(loss, name).apply(lambda t: t.add_(torch.randn_like(t)))
        before = {n: getattr(loss, n).clone() for n in loss._modules if n.startswith("target_")}
        tr.agent.target_updater.step()
        mine = {n: getattr(loss, n).clone() for n in before}
        for n, t in before.items():
            getattr(loss, n).update_(t)
        theirs.step()
        flat = lambda td: torch.cat([x.detach().flatten() for x in td.values(True, True)])  # noqa: E731
        for n in before:
            assert (flat(mine[n]) - flat(getattr(loss, n))).abs().max() < 1e-7, (algo, n)
            assert (flat(mine[n]) - flat(before[n])).abs().max() > 0, (algo, n)


def test_polyak_update_averages_the_losses_own_tensors_not_aliases(tmp_path):
    """The target update's tensors are the loss's own objects (no ``.data`` views of them): an alias is a
    second input to the compiled update, which AOTAutograd then rebuilds from a synthetic base every call."""
    for algo in ("ddpg", "td3", "sac"):
        tr = _trainer(tmp_path, f"agent={algo}")
        own = {id(t) for t in (*tr.agent.loss.parameters(), *tr.agent.loss.buffers())}
        ups = tr.agent.target_updater
        assert ups.sources and all(id(t) in own for t in (*ups.sources, *ups.targets)), algo


def test_td3_steps_its_actor_every_policy_delay_updates(tmp_path):
    tr = _trainer(tmp_path, "agent=td3", "agent.policy_delay=3")
    _fill(tr)
    actor = lambda: torch.cat([p.detach().flatten().clone() for p in tr.agent.actor.parameters()])  # noqa: E731

    def critic():
        return torch.cat([p.detach().flatten().clone() for p in tr.agent.loss.qvalue_network_params.values(True, True)])

    moved = []
    for _ in range(6):
        a0, c0 = actor(), critic()
        tr.update()
        moved.append((not torch.equal(a0, actor()), not torch.equal(c0, critic())))
    assert moved == [(True, True), (False, True), (False, True)] * 2


def test_critic_bias_is_zero_for_a_critic_that_predicts_the_return(tmp_path):
    """Validator.critic_bias: Q(s, a) minus the discounted return, bootstrapped at the event end.
    With gamma = 0 and a critic that outputs the step's reward, the bias is 0."""
    tr = _trainer(tmp_path)
    v = tr.validator
    N, T = 3, 6
    L = torch.tensor([6, 4, 2])
    traj = {
        "v": torch.rand(N, T),
        "gap": torch.rand(N, T) + 5,
        "rel": torch.zeros(N, T),
        "accel": torch.rand(N, T),
        "reward": torch.rand(N, T),
        "length": L,
    }
    v.gamma = 0.0
    lookup = {}
    for i in range(N):
        for t in range(T):
            lookup[(round(float(traj["accel"][i, t]), 6))] = float(traj["reward"][i, t])
    v.q_values = lambda critic, obs, act, extra=None: torch.tensor(
        [lookup.get(round(float(x), 6), 0.0) for x in act.reshape(-1)]
    ).reshape(act.shape[:-1])
    actor, critic = v._stacked([v.agent_snapshot(0)])
    [(bias, ret)] = v.critic_bias([traj], actor, critic)
    assert bias == pytest.approx(0.0, abs=1e-6)  # float32 means of the same numbers
    mask = torch.arange(T)[None] < (L - 1)[:, None]
    assert ret == pytest.approx(float(traj["reward"][mask].mean()), rel=1e-6)  # a float32 mean against a float64 one


# ------------------------------------------------------------------ algorithms end to end
@pytest.mark.slow
@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_algo_trains_resumes_and_evaluates(algo, tmp_path):
    """train.py and its resume in new processes, evaluate.py in this one (conftest.run_app)."""
    d = tmp_path / algo
    _train(d, f"agent={algo}", NO_GEN)
    m = json.loads((d / "metrics.json").read_text())
    assert m["training"]["algo"] == algo and m["training"]["updates"] > 0
    eco = m["models"]["ecofollower"]
    assert all(math.isfinite(eco[k]) for k in ("fuel_mean", "headway_median", "jerk_median"))
    val = m["training"]["validation"]
    assert all(math.isfinite(r["q_bias"]) for r in val)
    s = torch.load(d / "last.pt", weights_only=True)
    assert s["algo"] == algo
    r = tmp_path / "resumed"
    shutil.copytree(d, r)
    _resume(r, "episodes=60", f"hydra.run.dir={tmp_path / 'h'}")
    m2 = json.loads((r / "metrics.json").read_text())
    assert m2["training"]["episodes"] >= 60 and m2["training"]["updates"] > m["training"]["updates"]
    ev_args = [f"checkpoint={d}", "data.n_events=80", "fuel_models=[vt_micro]", f"hydra.run.dir={tmp_path / 'ev'}"]
    assert run_app("evaluate.py", *ev_args) == 0
    ev = json.loads((tmp_path / "ev" / "metrics.json").read_text())["models"]["ecofollower"]
    assert ev["fuel_mean"] == pytest.approx(eco["fuel_mean"], rel=1e-9)  # the same deterministic policy


@pytest.mark.slow
def test_early_stop_stops_at_the_plateau(tmp_path):
    _train(
        tmp_path,
        NO_GEN,
        "episodes=100000",
        "eval_interval=10",
        "early_stop=2",
        "agent.lr_actor=1e-12",
        "agent.lr_critic=1e-12",
    )
    m = json.loads((tmp_path / "metrics.json").read_text())["training"]
    assert m["stopped_early"] is True and m["episodes"] < 1000
    val = [r["score"] for r in m["validation"]]
    assert max(val[-2:]) <= max(val[:-2])  # the last two validations did not beat the best


@pytest.mark.slow
def test_resume_refuses_a_checkpoint_of_another_algorithm(trained_run, tmp_path):
    d = tmp_path / "ddpg"
    shutil.copytree(trained_run[0], d)  # the session's DDPG run (conftest.trained_run)
    s = torch.load(d / "last.pt", weights_only=True)
    s["algo"] = "sac"
    torch.save(s, d / "last.pt")
    p = _resume(d, f"hydra.run.dir={tmp_path / 'h'}", check=False)
    assert p.returncode == 2 and "cannot resume it as 'ddpg'" in p.stderr


def test_agent_yaml_files_match_the_schema():
    """conf/agent/ddpg.yaml repeats no value that could drift from AgentConfig (the one source of
    the defaults); td3/sac change only their own keys."""
    from eco_torchrl.apps.config import compose
    from eco_torchrl.params import AgentConfig

    ref = OmegaConf.to_container(OmegaConf.structured(AgentConfig))
    assert OmegaConf.to_container(compose("config", []).agent) == ref
    for algo, own in {
        "td3": {"algo", "policy_delay", "policy_noise", "noise_clip"},
        "sac": {"algo", "lr_actor", "lr_critic", "alpha_init", "lr_alpha", "target_entropy"},
    }.items():
        c = OmegaConf.to_container(compose("config", [f"agent={algo}"]).agent)
        assert c["algo"] == algo and {k for k in c if c[k] != ref[k]} <= own


def test_grad_clipping_equals_torchs_per_network():
    from eco_torchrl.rl.update import clip_member_grads

    torch.manual_seed(0)
    nets = [torch.nn.Linear(3, 5), torch.nn.Linear(4, 2), torch.nn.Linear(2, 2)]
    grads = [[torch.randn_like(p) * s for p in n.parameters()] for n, s in zip(nets, (10.0, 0.01, 3.0))]
    ref = []
    for n, gs in zip(nets, grads):
        for p, g in zip(n.parameters(), gs):
            p.grad = g.clone()
        torch.nn.utils.clip_grad_norm_(list(n.parameters()), 1.0)
        ref.append([p.grad.clone() for p in n.parameters()])
    # the same networks as a population of one: every gradient with its member axis in front ([1, ...]), one
    # flat list as the update has them, a group of indices per network
    flat = [g.unsqueeze(0) for gs in grads for g in gs]
    starts = [0, 2, 4]
    groups = [[(s, 0), (s + 1, 0)] for s in starts]
    clipped = clip_member_grads(flat + [None], groups + [[(6, 0)]], 1.0, 1)  # (a network without gradients)
    assert clipped[6] is None
    for s, r in zip(starts, ref):
        assert all(
            torch.allclose(clipped[s + k][0], q, rtol=1e-6, atol=1e-7) for k, q in enumerate(r)
        )  # float32 norms of the same grads in another order
    assert not torch.allclose(ref[0][0], grads[0][0]) and torch.allclose(ref[1][0], grads[1][0])  # clipped / not


def test_grad_clipping_is_per_member():
    """Stacked parameters of 3 members (TD3's twin layout too: member axis 1): each member's slice is
    clipped by its own norm, exactly as torch's clip_grad_norm_ clips that member's network alone."""
    from eco_torchrl.rl.update import clip_member_grads

    torch.manual_seed(1)
    P = 3
    for ax in (0, 1):
        shape_w, shape_b = ((P, 5, 3), (P, 5)) if ax == 0 else ((2, P, 5, 3), (2, P, 5))
        scale = torch.tensor([10.0, 0.01, 3.0]).reshape([P if i == ax else 1 for i in range(len(shape_w))])
        before = (
            torch.randn(shape_w) * scale,
            torch.randn(shape_b) * scale.reshape([P if i == ax else 1 for i in range(len(shape_b))]),
        )
        w, b = clip_member_grads(list(before), [[(0, ax), (1, ax)]], 1.0, P)
        for m in range(P):
            gw, gb = before[0].select(ax, m).clone(), before[1].select(ax, m).clone()
            pw, pb = torch.zeros_like(gw, requires_grad=True), torch.zeros_like(gb, requires_grad=True)
            pw.grad, pb.grad = gw, gb
            torch.nn.utils.clip_grad_norm_([pw, pb], 1.0)
            assert torch.allclose(w.select(ax, m), pw.grad, rtol=1e-6, atol=1e-7)  # float32 norms in another order
            assert torch.allclose(b.select(ax, m), pb.grad, rtol=1e-6, atol=1e-7)  # (the same)
        assert not torch.allclose(w.select(ax, 0), before[0].select(ax, 0))  # member 0 clipped
        assert torch.equal(w.select(ax, 1), before[0].select(ax, 1))  # member 1 (small) untouched


def test_fast_annealing_is_torchrls_step_bit_for_bit():
    from torchrl.modules import OrnsteinUhlenbeckProcessModule

    from eco_torchrl.rl.builders import action_spec_of, anneal_exploration_

    spec = action_spec_of(OmegaConf.create({"a_min": -2.0, "a_max": 2.0}))
    mine, ref = (
        OrnsteinUhlenbeckProcessModule(spec=spec, eps_init=1.0, eps_end=0.0833, annealing_num_steps=7777)
        for _ in range(2)
    )
    for n in (1280, 1280, 333, 5000, 1280, 1):  # through the end of the annealing and past it
        anneal_exploration_(mine, n)
        ref.step(n)
        assert mine.eps.item() == ref.eps.item(), n
    assert ref.eps.item() == pytest.approx(0.0833)


# ------------------------------------------------------------------ learning from the oracle (rl/levers/demonstrations.py)
def _plan_file(tmp_path, es, accel, env_cfg, name="oracle"):
    """An oracle run dir holding ``accel`` as the plan of ``es`` (the file python -m eco_torchrl.oracle writes)."""
    from eco_torchrl.control.oracle import trajectories as tj

    d = tmp_path / name
    d.mkdir()
    tj.save(
        d / tj.FILE,
        names=es.names,
        data=es.source,
        split="train",
        accel=accel,
        length=es.length,
        converged=torch.ones(len(es), dtype=torch.bool),
        env_cfg=env_cfg,
        config_yaml="",
    )
    return d


def test_the_demonstrations_are_the_plans_observations_and_commands(tmp_path):
    """A plan that is the humans' own accelerations gives, as pairs, the recorded observations (gap range and
    normalisation applied, as the training env's; the gap the env's) and the recorded accelerations at every step
    with a command,
    on every event the replay drives as recorded (no acceleration beyond the bounds, no collision); an event
    whose replay collides gives its steps up to the collision."""
    from eco_torchrl.control.oracle.trajectories import replay
    from eco_torchrl.rl.builders import observe, record_observation
    from eco_torchrl.rl.levers.demonstrations import oracle_demonstrations

    tr = _trainer(tmp_path, "env.obs=[v,gap,rel,accel,lead_accel]")
    e, train = tr.cfg.env, tr.splits.train
    raw = train.human_accel(e.dt)
    acc = raw.clamp(e.a_min, e.a_max)
    d = _plan_file(tmp_path, train, acc, e)
    demos = oracle_demonstrations(d, train, e, lambda x: observe(x, 100.0), tr.loc, tr.scale)
    traj = replay(train, acc, e)
    L = traj["length"]
    N, T = train.td["v"].shape
    mask = torch.arange(T)[None] < (L - 1)[:, None]
    assert len(demos) == int((L - 1).sum()) and demos.events == len(train)
    assert torch.allclose(demos.action.squeeze(-1), acc.float()[:, :T][mask])
    ev = torch.arange(N)[:, None].expand(N, T)[mask]
    as_recorded = (L == train.length) & ((raw - acc).abs() < 1e-9).all(1)
    assert int(as_recorded.sum()) >= 5
    rows = as_recorded[ev]
    want = record_observation(train, e)[mask].float()
    want[:, 1] = traj["gap"].float()[:, :T][mask]  # the gap the env integrates (the record's is measured)
    want = (observe(want, 100.0) - tr.loc) / tr.scale
    assert torch.allclose(demos.obs[rows], want[rows], atol=1e-3)


def test_demonstrations_come_only_from_the_training_events(tmp_path, capsys):
    from eco_torchrl.rl.levers.demonstrations import DemonstrationError, oracle_demonstrations

    tr = _trainer(tmp_path)
    e, val = tr.cfg.env, tr.splits.val
    d = _plan_file(tmp_path, val, val.human_accel(e.dt), e, "val_oracle")
    with pytest.raises(DemonstrationError, match="training events only"):
        oracle_demonstrations(d, tr.splits.train, e, lambda x: x)
    rc = run_app("train.py", *FAST, "data.n_events=40", f"agent.demo_oracle={d}", "agent.bc_pretrain_steps=5",
                 f"hydra.run.dir={tmp_path / 'run'}")  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "error: agent.demo_oracle=" in err and "Traceback" not in err, err[-2000:]


def test_bc_pretraining_clones_the_plan_and_the_bc_term_joins_the_actor_loss(tmp_path):
    """Pretraining lowers every member's BC loss and sets the target actor to the cloned one; with bc_weight
    the update carries loss_bc, which decays to 0 at bc_anneal_frac of the budget."""
    from eco_torchrl.env.rollout import idm_trajectories
    from eco_torchrl.params import IDMParams
    from eco_torchrl.rl.levers.demonstrations import bc_loss

    tr0 = _trainer(tmp_path / "a")
    e, train = tr0.cfg.env, tr0.splits.train
    d = _plan_file(tmp_path, train, idm_trajectories(train, IDMParams(), e)["accel"], e)  # a function of the state
    tr = _trainer(
        tmp_path / "b", f"agent.demo_oracle={d}", "agent.bc_pretrain_steps=200", "agent.bc_weight=2.0",
        "agent.bc_anneal_frac=0.5",
    )  # fmt: skip
    ag, (lever,) = tr.agent, tr.levers
    assert lever.name == "demonstrations"
    before = float(bc_loss(ag.actor, lever.demos, [torch.Generator().manual_seed(0)], 4096).mean().detach())
    lever.before_training(tr.run)
    after = float(bc_loss(ag.actor, lever.demos, [torch.Generator().manual_seed(0)], 4096).mean().detach())
    assert after < 0.5 * before, (before, after)
    flat = lambda td: torch.cat([t.flatten() for k, t in td.flatten_keys().items() if "action_" not in k])  # noqa: E731
    assert torch.equal(flat(ag.loss.target_actor_network_params), flat(ag.loss.actor_network_params))
    _fill(tr)
    out, _ = tr.update()
    assert "loss_bc" in out and float(out["loss_bc"][0]) > 0
    for prog in tr.progress:
        prog.frames = tr.frame_budget // 2
    assert "loss_bc" not in tr.update()[0]


def test_demonstration_transitions_are_what_the_training_env_gives_the_plan(tmp_path):
    """oracle_transitions: the training env itself (its transforms: gap range, normalisation) driven by the plan at each slot's event and step gives, transition for transition, the
    demonstrations' observation, command, reward (each member's own weights), next observation and flags."""

    from eco_torchrl.rl.builders import observe
    from eco_torchrl.rl.levers.demonstrations import oracle_transitions

    extra = ("env.obs=[v,gap,rel,lead_preview]", "env.preview_s=1", "env.preview_points=2", "safety=none")
    tr = _trainer(tmp_path / "t", *extra)
    e, train = tr.cfg.env, tr.splits.train
    acc = train.human_accel(e.dt).clamp(e.a_min, e.a_max).float()
    d = _plan_file(tmp_path, train, acc, e)
    r2 = tr.cfg.reward.__class__(**{**vars(tr.cfg.reward), "w_fuel": 3.0})
    demos = oracle_transitions(d, train, e, [tr.cfg.reward, r2], lambda x: observe(x, 100.0), tr.loc, tr.scale)
    assert demos.shape[0] == 2 and not torch.equal(demos[0]["next", "reward"], demos[1]["next", "reward"])
    _assert_env_gives(tr.env, acc, demos[0])


def _assert_env_gives(env, plan, demos, keys=("observation", "action", ("next", "observation"), ("next", "reward"))):
    """The env driven by ``plan`` [N, T] at each slot's event and step gives, transition for transition, the
    demonstrations ``demos`` [M]."""
    from tensordict.nn import TensorDictModule

    # where each event's steps start in the demonstrations (events in order, steps 0..L-2; a replay of the
    # humans' clamped accelerations may end early at a collision)
    start = torch.cat([torch.zeros(1, dtype=torch.long), (demos["next", "done"].squeeze(-1).nonzero()[:, 0] + 1)[:-1]])
    pol = TensorDictModule(
        lambda ev, t: plan[ev.long(), t.long()].unsqueeze(-1), in_keys=["event", "t"], out_keys=["action"]
    )
    roll = env.rollout(60, pol, break_when_any_done=False)
    n = 0
    for b in (roll["t"][:, 0].squeeze(-1) == 0).nonzero()[:, 0].tolist():  # the slots that start an event
        k = int(start[int(roll["event"][b, 0])])
        for t in range(60):
            got, want = roll[b, t], demos[k + t]
            for key in keys:
                assert torch.allclose(got[key], want[key], atol=1e-4), (b, t, key)
            assert bool(got["next", "done"]) == bool(want["next", "done"])
            n += 1
            if bool(got["next", "done"]):
                break
    assert n > 100, n


@pytest.mark.parametrize("obs_norm", ["true", "false"])
def test_the_trainers_demonstration_transitions_match_its_env(tmp_path, obs_norm):
    """With agent.demo_fraction, the transitions the lever mixes into the replay are what the trainer's env
    gives the plan (a previewing observation): normalised with agent.obs_norm, raw without."""
    extra = ("env.obs=[v,gap,rel,lead_preview]", "env.preview_s=1", "env.preview_points=2", "safety=none")
    tr0 = _trainer(tmp_path / "a", *extra, f"agent.obs_norm={obs_norm}")
    e, train = tr0.cfg.env, tr0.splits.train
    acc = train.human_accel(e.dt).clamp(e.a_min, e.a_max).float()
    d = _plan_file(tmp_path, train, acc, e)
    tr = _trainer(
        tmp_path / "b", *extra, f"agent.obs_norm={obs_norm}", f"agent.demo_oracle={d}", "agent.demo_fraction=0.5"
    )
    _assert_env_gives(tr.env, acc, tr.levers[0].transitions[0])


def test_demo_fraction_mixes_the_oracles_transitions_into_every_members_batches_and_anneals(tmp_path, capsys):
    """agent.demo_fraction: the last round(f x n) transitions of every member's replay batch are its own draws
    from the oracle's transitions (the first n - k its own replay data), the share decaying to 0 at
    demo_anneal_frac of the budget; without demo_oracle the config says so."""
    from tensordict import TensorDict

    from eco_torchrl.rl.levers.demonstrations import mix_demonstrations

    own = TensorDict({"x": torch.zeros(2, 3, 8, 1)}, [2, 3, 8])
    demos = TensorDict({"x": torch.stack([torch.arange(1, 6.0), -torch.arange(1, 6.0)]).unsqueeze(-1)}, [2, 5])
    gens = [torch.Generator().manual_seed(s) for s in (0, 1)]
    out = mix_demonstrations(own, demos, gens, 0.25)
    assert out.shape == own.shape and (out["x"][..., :6, :] == 0).all()
    assert (out["x"][0, :, 6:] >= 1).all() and (out["x"][1, :, 6:] <= -1).all()  # each member its own demos
    assert mix_demonstrations(own, demos, gens, 0.01) is own  # round(0.08) = 0: nothing replaced
    tr0 = _trainer(tmp_path / "a")
    e, train = tr0.cfg.env, tr0.splits.train
    d = _plan_file(tmp_path, train, train.human_accel(e.dt).clamp(e.a_min, e.a_max), e)
    tr = _trainer(tmp_path / "b", f"agent.demo_oracle={d}", "agent.demo_fraction=0.5", "agent.demo_anneal_frac=0.5")
    (lever,) = tr.levers
    assert lever.transitions.shape[0] == 1 and lever.share(tr.fraction) == 0.5
    _fill(tr)
    for prog in tr.progress:
        prog.frames = tr.cfg.agent.warmup_frames
    assert "loss_actor" in tr.update_batch(tr.cfg.agent.warmup_frames)
    for prog in tr.progress:
        prog.frames = tr.frame_budget // 2
    assert lever.share(tr.fraction) == 0.0
    capsys.readouterr()
    rc = run_app("train.py", *FAST, "agent.demo_fraction=0.2", f"hydra.run.dir={tmp_path / 'run'}")
    err = capsys.readouterr().err
    assert rc == 2 and "agent.demo_fraction: > 0 needs agent.demo_oracle" in err, err[-2000:]


def test_an_oracle_file_of_a_retired_source_is_refused_in_one_line(tmp_path):
    """Oracle files solved from a policy's states (DAgger-style) or on stress scenarios (until 0.4.0) carry the
    record of their events (``origin``): demonstrations from them are refused with the reason, not misread."""
    from eco_torchrl.control.oracle import trajectories as tj
    from eco_torchrl.rl.levers.demonstrations import DemonstrationError, oracle_demonstrations

    tr = _trainer(tmp_path / "a")
    e, train = tr.cfg.env, tr.splits.train
    d = _plan_file(tmp_path, train, train.human_accel(e.dt).clamp(e.a_min, e.a_max), e)
    assert len(oracle_demonstrations(d, train, e, lambda x: x)) > 0
    f = torch.load(d / tj.FILE, weights_only=True)
    f["origin"] = {"format": "eco_torchrl.relabel/1"}
    torch.save(f, d / tj.FILE)
    with pytest.raises(DemonstrationError, match="retired in 0.4.0") as err:
        oracle_demonstrations(d, train, e, lambda x: x)
    assert "\n" not in str(err.value)


def test_a_plan_that_did_not_converge_is_no_demonstration(tmp_path):
    from eco_torchrl.control.oracle import trajectories as tj
    from eco_torchrl.rl.levers.demonstrations import oracle_demonstrations

    tr = _trainer(tmp_path / "a")
    e, train = tr.cfg.env, tr.splits.train
    d = _plan_file(tmp_path, train, train.human_accel(e.dt).clamp(e.a_min, e.a_max), e)
    full = oracle_demonstrations(d, train, e, lambda x: x)
    f = torch.load(d / tj.FILE, weights_only=True)
    f["converged"][[0, 3]] = False
    torch.save(f, d / tj.FILE)
    part = oracle_demonstrations(d, train, e, lambda x: x)
    steps = (train.length - 1).tolist()  # pairs per event (the humans' clamped replay: no early end here)
    assert part.events == len(train) - 2 and part.left_out == 2
    assert len(part) == len(full) - steps[0] - steps[3]
    assert torch.equal(part.obs[: steps[1] + steps[2]], full.obs[steps[0] : steps[0] + steps[1] + steps[2]])


# ------------------------------------------------------------------ n-step returns, LayerNorm critics
def test_n_step_transitions_sum_rewards_within_an_episode_and_take_the_window_ends_flags():
    """agent.n_step: each reward is the discounted sum of up to n rewards of its episode within the
    batch, the next observation the one after them, steps_to_next_obs = k; a window that reaches a
    collision (terminated) carries its terminated flag, so the target never bootstraps past it."""
    from tensordict import TensorDict

    from eco_torchrl.rl.builders import REPLAY_KEYS, n_step_transitions

    B, T, g = 2, 6, 0.5
    z = lambda: torch.zeros(B, T, 1, dtype=torch.bool)  # noqa: E731
    td = TensorDict(
        {
            "observation": torch.arange(B * T).float().reshape(B, T, 1),
            "action": torch.zeros(B, T, 1),
            "next": {
                "observation": torch.arange(B * T).float().reshape(B, T, 1) + 1,
                "reward": torch.arange(1, B * T + 1).float().reshape(B, T, 1),
                "done": z(),
                "terminated": z(),
                "truncated": z(),
            },
        },
        [B, T],
    )
    td["next", "done"][0, 3] = td["next", "terminated"][0, 3] = True  # a collision at step 3 of row 0
    out = n_step_transitions(td, 3, g)
    assert set(out.keys(True, True)) == {*REPLAY_KEYS, "steps_to_next_obs"}
    r = td["next", "reward"][..., 0]
    assert out["steps_to_next_obs"].reshape(B, T).tolist() == [[3, 3, 2, 1, 2, 1], [3, 3, 3, 3, 2, 1]]
    assert float(out["next", "reward"][0, 0]) == pytest.approx(float(r[0, 0] + g * r[0, 1] + g * g * r[0, 2]))
    assert float(out["next", "reward"][0, 2]) == pytest.approx(float(r[0, 2] + g * r[0, 3]))  # stops at the end
    assert out["next", "observation"][..., 0].tolist() == [[3, 4, 4, 4, 6, 6], [9, 10, 11, 12, 12, 12]]
    assert out["next", "terminated"][..., 0].tolist() == [[False, True, True, True, False, False], [False] * 6]
