"""The algorithm registry (rl/algorithms/) and the compiled update (rl/update.py): every algorithm is one
module and one YAML, trains lone (and, where it can, as a population), and its compiled update gives the
eager update's parameters."""

import math
import re
import shutil
from pathlib import Path
from unittest.mock import patch

import pytest
import torch
from conftest import SMALL, typed_config

from eco_torchrl.data import build_splits
from eco_torchrl.rl.algorithms import algorithm_class, names
from eco_torchrl.rl.builders import make_collector
from eco_torchrl.rl.trainer import Member, Trainer

ROOT = Path(__file__).resolve().parents[1]
PAIRS = [
    ("ddpg", 1), ("ddpg", 2), ("td3", 1), ("td3", 2), ("sac", 1), ("sac", 2), ("crossq", 1), ("redq", 1),
    ("redq", 2), ("tqc", 1), ("tqc", 2),
]  # fmt: skip


def _trainer(run_dir, *extra, members: int = 1):
    cfg = typed_config("config", [*SMALL, *extra])
    ms = [Member(s, cfg.reward, Path(run_dir), {}) for s in range(members)] if members > 1 else None
    tr = Trainer(cfg, build_splits(cfg.data), run_dir, members=ms)
    it = iter(make_collector(tr.env, tr.collect_policy, cfg.agent))
    for _ in range(2):
        tr.buffer.extend(tr.replay_batch(next(it)))
    return tr


def _params(tr) -> list:
    return [p.detach().clone() for g in tr.agent.optimizer.param_groups for p in g["params"]]


def test_the_registry_is_the_modules_and_their_yamls():
    """``agent.algo``'s choices are the registry's modules, each with its conf/agent/<name>.yaml, and each
    module's class carries its own name."""
    yamls = {p.stem for p in (ROOT / "conf" / "agent").glob("*.yaml")}
    assert set(names()) == yamls >= {"ddpg", "td3", "sac", "crossq", "redq", "tqc"}
    for n in names():
        assert algorithm_class(n).name == n
    with pytest.raises(ValueError, match="agent.algo must be one of .*ddpg.*got 'ppo'"):
        algorithm_class("ppo")


def test_nothing_outside_the_registry_branches_on_an_algorithms_name():
    pattern = re.compile(r"""algo\s*(==|!=|in)\s*[("']|\.algo\s*==""")
    hits = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in (ROOT / "eco_torchrl").rglob("*.py")
        if "algorithms" not in p.parts
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert hits == []


def test_the_loop_names_no_lever():
    """The trainer, the builders, the validator and the env name no lever (its module name or its keys):
    the levers join through their hooks alone (rl/levers/). The loop fits on one screen."""
    import ast

    from eco_torchrl.rl import levers

    pattern = re.compile("|".join(["demo", "bc_", "critic_obs", "relabel", *levers.names()]))
    core = [ROOT / "eco_torchrl/rl" / f for f in ("trainer.py", "builders.py", "validator.py")]
    core += sorted((ROOT / "eco_torchrl/env").rglob("*.py"))
    hits = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in core
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert hits == []
    tree = ast.parse((ROOT / "eco_torchrl/rl/trainer.py").read_text())
    train = next(
        n for c in tree.body if isinstance(c, ast.ClassDef) for n in c.body if getattr(n, "name", "") == "train"
    )
    assert train.end_lineno - train.lineno + 1 <= 80


def test_a_lever_joins_through_its_hooks(tmp_path):
    """A lever of one's own, put in a trainer's list: ``on_samples`` sees every member's batch of every
    update of a batch and what it returns is trained on, ``loss_terms`` adds a term to the compiled update
    (its loss reported per member), ``before_training`` runs once from frame 0."""
    from eco_torchrl.rl.levers import Lever

    class Probe(Lever):
        name = "probe"

        def __init__(self):
            self.calls = {"before": 0, "samples": [], "terms": 0}

        def before_training(self, run):
            self.calls["before"] += 1

        def on_samples(self, samples, fraction):
            self.calls["samples"].append((tuple(samples.shape), fraction))
            return samples

        def loss_terms(self, fraction, step_actor):
            self.calls["terms"] += 1
            return (("loss_probe", lambda agent, w: (0.0 * w).expand(agent.members), (torch.ones(1),)),)

    tr = _trainer(tmp_path, "episodes=3", "agent.compile=false")
    probe = Probe()
    tr.levers.append(probe)
    losses = tr.update_batch(tr.cfg.agent.warmup_frames)
    assert probe.calls["samples"] == [((1, 4, 32), 0.0)] and probe.calls["terms"] == 4
    assert "loss_probe" in losses and losses["loss_probe"].shape == (1,)
    tr.train(progress_bar=False)
    assert probe.calls["before"] == 1


@pytest.mark.parametrize("algo,members", PAIRS)
def test_every_algorithm_updates_every_member(tmp_path, algo, members):
    """A few eager updates of each algorithm move its actor and critic, with finite losses per member."""
    tr = _trainer(tmp_path, f"agent={algo}", "agent.compile=false", "agent.policy_delay=2", members=members)
    before = _params(tr)
    for _ in range(4):
        losses, finite = tr.update()
        assert bool(finite)
    assert all(v.shape == (members,) for v in losses.values())
    moved = [not torch.equal(a, b) for a, b in zip(before, _params(tr))]
    assert sum(moved) >= len(moved) - 1  # (the SAC family's temperature: moved too, or fixed)
    rows = tr.validator()  # every member validated: its exported actor driven, its critic's bias read
    assert len(rows) == members and all(math.isfinite(r["score"]) and math.isfinite(r["q_bias"]) for r in rows)


def test_crossq_refuses_a_population_in_one_line(tmp_path):
    with pytest.raises(ValueError, match="agent.algo=crossq: its batch-renormalised critics"):
        _trainer(tmp_path, "agent=crossq", "agent.compile=false", members=2)


@pytest.mark.parametrize("algo", ["sac", "tqc", "redq"])
def test_the_members_temperature_is_torchrls_arithmetic(tmp_path, algo):
    """A lone SAC-family run's losses (its temperature the actor's, TorchRL's held at 1) are TorchRL's own
    loss's, built on the same networks with its learned temperature at the member's value, on the same
    batch and random draws: the actor's, the critics' and the temperature's (the temperature's gradient
    too; REDQ's with its clamp to 0.1-10)."""
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ProbabilisticActor, TanhNormal
    from torchrl.objectives import REDQLoss, SACLoss, TQCLoss

    tr = _trainer(tmp_path, f"agent={algo}", "agent.compile=false")
    ours = tr.agent.loss
    temp = next(m for m in tr.agent.actor.modules() if type(m).__name__ == "MemberTemperature")
    with torch.no_grad():
        temp.log_alpha.fill_(math.log(0.37))
    net = next(m for m in tr.agent.actor.modules() if type(m) is TensorDictModule).module
    spec = tr.agent.actor.spec["action"]
    plain_actor = ProbabilisticActor(
        TensorDictModule(torch.nn.Sequential(net[0], net[1]), in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high},
        return_log_prob=False,
    )
    a = tr.cfg.agent
    kwargs = {"num_qvalue_nets": int(a.num_critics), "alpha_init": 0.37, "action_spec": spec}
    kwargs |= {"reduction": "none", "scalar_output_mode": "exclude", "delay_qvalue": True}
    plain_cls, extra = {
        "sac": (SACLoss, {"loss_function": "l2"}),
        "tqc": (TQCLoss, {"top_quantiles_to_drop_per_net": int(a.drop_quantiles)}),
        "redq": (REDQLoss, {"loss_function": "l2", "sub_sample_len": int(a.critic_subsample)}),
    }[algo]
    plain = plain_cls(plain_actor, tr.agent.critic, **kwargs, **extra)
    plain.make_value_estimator(gamma=a.gamma)
    with torch.no_grad():
        for name in ("qvalue_network_params", "target_qvalue_network_params"):
            getattr(plain, name).update_(getattr(ours, name))
    batch = tr.buffer.sample(32)
    torch.manual_seed(3)
    a = ours(batch.clone())
    torch.manual_seed(3)
    b = plain(batch.clone())
    for k in ("loss_actor", "loss_qvalue", "loss_alpha"):
        assert torch.allclose(a[k], b[k], rtol=1e-5, atol=1e-6), (k, float((a[k] - b[k]).abs().max()))
    (g_ours,) = torch.autograd.grad(a["loss_alpha"].mean(), temp.log_alpha)
    (g_plain,) = torch.autograd.grad(b["loss_alpha"].mean(), plain.log_alpha)
    assert torch.allclose(g_ours, g_plain.reshape(1), rtol=1e-5), (g_ours, g_plain)


@pytest.mark.parametrize("algo", ["sac", "tqc", "redq"])
def test_each_row_gets_its_own_members_temperature(tmp_path, algo):
    """In a population of 2 with temperatures 0.2 and 3.0, every distribution the loss builds (the
    actor's, the targets', REDQ's stacked pair) multiplies member 0's rows by 0.2 and member 1's by 3.0;
    each member's temperature loss moves its own temperature only."""
    from eco_torchrl.rl.algorithms import base

    tr = _trainer(tmp_path, f"agent={algo}", "agent.compile=false", members=2)
    temp = next(m for m in tr.agent.actor.modules() if isinstance(m, base.MemberTemperature))
    with torch.no_grad():
        temp.log_alpha.copy_(torch.tensor([0.2, 3.0]).log())
    seen, init = [], base.TemperedTanhNormal.__init__

    def spy(self, loc, scale, temperature, **kw):
        seen.append(temperature.detach().clone())
        init(self, loc, scale, temperature, **kw)

    with patch.object(base.TemperedTanhNormal, "__init__", spy):
        out = tr.agent.loss(tr.buffer.sample(32).reshape(-1))
    assert seen
    for t in seen:
        rows = t.reshape(-1, 2, 32)
        assert torch.allclose(rows[:, 0], torch.tensor(0.2)) and torch.allclose(rows[:, 1], torch.tensor(3.0))
    per = out.get("loss_alpha").reshape(-1, 2, 32)
    (g0,) = torch.autograd.grad(per[:, 0].mean(), temp.log_alpha, retain_graph=True)
    (g1,) = torch.autograd.grad(per[:, 1].mean(), temp.log_alpha)
    assert g0[1] == 0 and g1[0] == 0 and g0[0] != 0 and g1[1] != 0


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac", "redq", "tqc"])
def test_a_members_losses_depend_on_its_own_parameters_only(tmp_path, algo):
    """In a population of 2, every loss of member 0 has a zero gradient in every parameter slice of member
    1 (its networks and its temperature) and a nonzero one in its own: the members share a batch, never a
    parameter or a row (REDQ's losses hold a row per critic in front of the members' rows)."""
    tr = _trainer(tmp_path, f"agent={algo}", "agent.compile=false", members=2)
    ag = tr.agent
    out = ag.loss(tr.buffer.sample(32).reshape(-1))
    params = [p for g in ag.optimizer.param_groups for p in g["params"]]
    for k in (*ag.algorithm.critic_losses, "loss_actor"):
        first = out.get(k).reshape(-1, 2, 32)[:, 0].mean()
        grads = torch.autograd.grad(first, params, retain_graph=True, allow_unused=True)
        own = 0.0
        for p, g, ax in zip(params, grads, ag.member_axes):
            if g is None:
                continue
            assert float(g.narrow(ax, 1, 1).abs().max()) == 0.0, (k, p.shape)
            own += float(g.narrow(ax, 0, 1).abs().sum())
        assert own > 0, k


@pytest.mark.slow
@pytest.mark.parametrize(  # (TD3 lone: its two variants are td3-2's, its lone path ddpg-1's)
    "algo,members", [(a, m) for a, m in PAIRS if algorithm_class(a).compiles and (a, m) != ("td3", 1)]
)
def test_the_compiled_update_gives_the_eager_updates_parameters(tmp_path, algo, members):
    """agent.compile (the default: the whole update under one torch.compile) changes the speed, not the
    parameters: after four updates on the same batches (TD3's and CrossQ's actor steps and the steps
    between them among them, and a batch of another size) every parameter of every member is the eager update's, within float32 (the
    compiled kernels fuse and reorder the eager reductions). Inductor draws its random numbers as eager
    torch does (``fallback_random``), so the algorithms that sample draw the same noise. (CrossQ runs
    eagerly: compiled, its batch-renorm statistics drifted by up to 2e-3 here.)"""
    if not (shutil.which("cc") or shutil.which("gcc") or shutil.which("g++")):
        pytest.skip("torch.compile on CPU needs a C++ compiler (none on PATH); training falls back to eager")
    import torch._inductor.config as inductor

    runs = []
    for compiled in ("false", "true"):
        tr = _trainer(
            tmp_path / compiled, f"agent={algo}", f"agent.compile={compiled}", "agent.policy_delay=2", members=members
        )
        # (a batch of another size among them: the compiled update, run without its guards once traced,
        # traces it again)
        samples = [tr.buffer.sample(n) for n in (32, 32, 16, 32)]
        before = _params(tr)
        torch.manual_seed(0)
        with patch.object(inductor, "fallback_random", True):
            for s in samples:
                assert bool(tr.update(s)[1])
        runs.append((before, _params(tr)))
    (b0, eager), (b1, compiled) = runs
    assert all(torch.equal(a, b) for a, b in zip(b0, b1))  # the same start
    assert any(not torch.equal(a, b) for a, b in zip(b0, eager))  # and the updates moved it
    for a, b in zip(eager, compiled):
        assert torch.allclose(a, b, rtol=1e-4, atol=5e-5), (algo, members, float((a - b).abs().max()))


@pytest.mark.parametrize("algo,members", [("ddpg", 1), ("ddpg", 2), ("sac", 1), ("tqc", 1)])
def test_n_step_returns_and_layernorm_critics(tmp_path, algo, members):
    """agent.n_step=3 agent.critic_norm=true: the replay holds each transition's k (<= 3; TorchRL's TD(0)
    estimator discounts its bootstrap by gamma^k), the critics have a LayerNorm per hidden layer with one
    (weight, bias) per member, and every member's updates move it, with finite losses. CrossQ's critics,
    batch-renormalised, refuse the LayerNorm in one line."""
    from eco_torchrl.rl.population import StackedLayerNorm

    extra = (f"agent={algo}", "agent.compile=false", "agent.n_step=3", "agent.critic_norm=true")
    tr = _trainer(tmp_path, *extra, members=members)
    k = tr.buffer.sample(64)["steps_to_next_obs"]
    assert int(k.min()) >= 1 and int(k.max()) == 3
    critic = getattr(tr.agent.loss, algorithm_class(algo).critic_params.replace("_params", ""))
    assert sum(isinstance(m, StackedLayerNorm) for m in critic.modules()) == 2  # [64, 64]: Linear, LN, ReLU x 2
    ln = [v for k, v in getattr(tr.agent.loss, algorithm_class(algo).critic_params).items(True, True) if k[-2] in "14"]
    assert len(ln) == 4 and all(v.shape[-2] == members for v in ln)  # (the SAC family: [critics, members, 64])
    before = _params(tr)
    for _ in range(3):
        assert bool(tr.update()[1])
    assert all(not torch.equal(a, b) for a, b in zip(before, _params(tr)) if a.numel() > 1)
    with pytest.raises(ValueError, match="agent.critic_norm: crossq's critics are batch-renormalised"):
        _trainer(tmp_path / "crossq", "agent=crossq", "agent.critic_norm=true")


def test_prioritized_replay_draws_by_priority_weights_by_importance_and_learns_its_priorities(tmp_path):
    """agent.replay=prioritized: a new transition enters at the largest priority so far; member p draws
    index i with probability priority^alpha / sum (its own priorities: another member's do not move its
    draws); the importance weights are (size x prob)^-beta over their largest; an update writes each drawn
    transition's |TD error| as its priority; a population of 2 trains with finite losses."""
    from eco_torchrl.rl.population import MemberReplay, MemberStreams

    torch.manual_seed(0)
    rb = MemberReplay(100, MemberStreams([torch.Generator().manual_seed(k).get_state() for k in (1, 2)]), alpha=1.0)
    from tensordict import TensorDict

    rb.extend(TensorDict({"x": torch.arange(8.0).reshape(2, 4)}, [2, 4]))
    assert torch.equal(rb._priority(), torch.ones(4, 2))
    rb.set_priority(
        torch.tensor([[0], [3]]), torch.tensor([[7.0], [2.0]])
    )  # member 0: item 0 at 7; member 1: item 3 at 2
    rb.extend(TensorDict({"x": torch.zeros(2, 1)}, [2, 1]))
    assert rb._priority()[4].tolist() == [7.0, 2.0]  # the newest at each member's largest
    s = rb.sample(20000, beta=0.5)
    p0 = torch.tensor([7.0, 1, 1, 1, 7]) / 17
    freq = torch.bincount(s["index"][0], minlength=5).double() / 20000
    assert torch.allclose(freq, p0.double(), atol=0.01)  # 20,000 draws: standard error <= 0.0035
    w = s["weight"][0]
    assert float(w.max()) == pytest.approx(1.0) and float(w[s["index"][0] == 0][0]) == pytest.approx(
        float(((5 * p0[0]) / (5 * p0[1])) ** -0.5)
    )
    assert torch.equal(s["x"][1], torch.where(s["index"][1] < 4, s["index"][1] + 4.0, 0.0))  # member 1's own data

    for algo, members in (("ddpg", 1), ("ddpg", 2), ("sac", 1)):
        extra = (f"agent={algo}", "agent.replay=prioritized", "agent.compile=false")
        tr = _trainer(tmp_path / f"{algo}{members}", *extra, members=members)
        before = _params(tr)
        flat = tr.buffer._priority().clone()
        tr.update_batch(10**9)
        after = tr.buffer._priority()
        assert (after != flat).any(0).all()  # every member's drawn transitions got new priorities
        assert all(not torch.equal(a, b) for a, b in zip(before, _params(tr)) if a.numel() > 1)


def test_a_sac_policy_saved_before_the_members_temperature_still_evaluates():
    """A SAC-family actor saved by 0.9.0 or earlier (its network without the temperature, which was the
    loss's) loads, with the temperature at its initial value, and acts as the saved actor does."""
    from tensordict import TensorDict
    from tensordict.nn import InteractionType, TensorDictModule, set_interaction_type
    from tensordict.nn.distributions import NormalParamExtractor
    from torchrl.modules import ProbabilisticActor, TanhNormal

    from eco_torchrl.rl.builders import action_spec_of
    from eco_torchrl.rl.policy import _actor
    from eco_torchrl.rl.population import StackedMLP

    cfg = typed_config("config", ["agent=sac"])
    spec = action_spec_of(cfg.env)
    torch.manual_seed(0)
    mlp = StackedMLP(1, 3, 2, list(cfg.agent.actor_hidden))
    mlp.init_member_(0)
    net = torch.nn.Sequential(mlp, NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4))
    saved = ProbabilisticActor(  # (0.9.0's tanh_normal_actor)
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high},
        return_log_prob=False,
    )
    actor = _actor(cfg.agent, 3, cfg.env, [saved.state_dict()])
    temp = next(m for m in actor.modules() if type(m).__name__ == "MemberTemperature")
    assert float(temp.log_alpha.detach().exp()) == pytest.approx(cfg.agent.alpha_init)
    obs = TensorDict({"observation": torch.randn(1, 5, 3)}, [1, 5])
    with set_interaction_type(InteractionType.DETERMINISTIC), torch.no_grad():
        action = actor(obs.clone())["action"]
        assert torch.equal(action, saved(obs.clone())["action"]) and bool(torch.isfinite(action).all())
