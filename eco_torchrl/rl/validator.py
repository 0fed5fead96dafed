"""Validation and model selection: the deterministic policy on the validation events (Table-1 rows
against the validation humans, the reward per step, the critic's bias) and on the validation stress
scenarios (``val_stress``), and the score that picks best.pt."""

from __future__ import annotations

import contextlib

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..data import EventSet
from ..data.scenarios import scenario_set
from ..env.rollout import (
    classify,
    drive_together,
    evaluate_policy,
    metrics_of,
    model_trajectories,
    one_batch,
    reward_per_step,
    split_replicas,
)
from ..physics.metrics import compare_to_reference, step_masks
from ..physics.observation import ObsSpec, trajectory_observation
from .builders import action_spec_of, make_actor, make_critic, make_policy, observe
from .population import member_state, stacked_state

SCORE_RULE = (
    "reward per step on the data's validation events - 100 x (collisions + stalled events) - 10 x (% distance "
    "lag beyond select_max_lag_pct) - val_stress.penalty x (stalled + avoidably collided validation stress "
    "scenarios); the per-family validation stress rows (fuel per km against IDM's, emergency braking) are "
    "reported beside it, not scored"
)


def validation_score(m: dict, max_lag_pct: float = 1.0, stress_penalty: float = 100.0) -> float:
    """Model selection on the validation events (never the test set): the policy's own objective,
    the mean reward per step, among policies with no collision, no stalled event and at most
    ``max_lag_pct`` % less distance than the human drivers (each violation costs more than any reward
    difference), and, with validation stress scenarios (``val_stress``), none of them stalled or
    collided avoidably (``stress_penalty`` each)."""
    lag = max(0.0, -m["distance_gap_vs_human_pct"] - max_lag_pct)
    stress = m.get("stress_stalled", 0) + m.get("stress_avoidable_collisions", 0)
    return (
        m["reward_per_step"]
        - 100.0 * (m["collisions"] + m.get("stalled_events", 0))
        - 10.0 * lag
        - stress_penalty * stress
    )


# ---------------------------------------------------------------- validation
VAL_KEYS = (
    "score",
    "reward_per_step",
    "fuel_mean",
    "fuel_per_km_ml",
    "fuel_saving_vs_human_pct",
    "headway_median",
    "jerk_median",
    "collisions",
    "distance_gap_vs_human_pct",
    "stall_frac",
    "stalled_events",
    "distance_gap_vs_leader_pct",
    "q_bias",
    "q_return",
)
STRESS_VAL_KEYS = (
    "stress_stalled",
    "stress_avoidable_collisions",
    "stress_collisions",
    "stress_stall_frac",
    "stress_fuel_per_km_ml",
    "stress_emergency_brake_frac",
    "stress_distance_gap_vs_leader_pct",
    "stress_stalled_by_family",
    "stress_by_family",
)


class StressValidation:
    """The validation scenarios of ``val_stress``: ``n_per_family`` scenarios of each family, seeded
    ``[val_stress.seed, family index]`` (the stress suite evaluates seeds 0, 1, 2, ...: these are never
    among them), driven in one env batch with the validation events (``Validator.evaluate``); stalled
    scenarios, avoidable collisions, fuel per km."""

    def __init__(self, vcfg, env_cfg, reward_cfg, safety, idm=None):
        """``idm`` (IDMParams or None): drive IDM once over the same scenarios, so that each family's row
        also says how the policy compares with it (``fuel_per_km_vs_idm``, ``emergency_brake_idm``)."""
        self.env_cfg, self.reward_cfg, self.safety = env_cfg, reward_cfg, safety
        self.es, self.family = scenario_set(
            vcfg.families,
            vcfg.n_per_family,
            vcfg.seed,
            float(env_cfg.dt),
            float(env_cfg.a_emergency),
            vcfg.max_s,
            tag="val_stress",
        )
        self.env_cfg = one_batch(env_cfg, len(self.es))
        self.index = {
            f: torch.tensor([i for i, x in enumerate(self.family) if x == f]) for f in dict.fromkeys(self.family)
        }
        self.idm_rows = None
        if idm is not None:
            traj = model_trajectories("idm", self.es, self.env_cfg, reward_cfg, idm, safety=safety)
            self.idm_rows = self.by_family(traj, self.classify(traj), step_masks(traj["length"], traj["v"].shape[1])[1])

    def classify(self, traj: dict) -> dict:
        return classify(traj, self.es, self.env_cfg)

    def rows(self, traj: dict) -> dict:
        m = metrics_of(traj, self.env_cfg)
        cls = self.classify(traj)
        stalled = m["_per_event"]["stalled"]
        by_fam = {}
        for f, st in zip(self.family, stalled.tolist()):
            by_fam[f] = by_fam.get(f, 0) + int(st)
        _, step_m, _ = step_masks(traj["length"], traj["v"].shape[1])
        eb = float(traj["emergency_brake"][step_m].double().mean()) if "emergency_brake" in traj else None
        return {
            "stress_stalled": int(stalled.sum()),
            "stress_avoidable_collisions": int(cls["avoidable"].sum()),
            "stress_collisions": int(cls["collided"].sum()),
            "stress_stall_frac": m["stall_frac"],
            "stress_fuel_per_km_ml": m["fuel_per_km_ml"],
            "stress_emergency_brake_frac": eb,
            "stress_distance_gap_vs_leader_pct": m["distance_gap_vs_leader_pct"],
            "stress_stalled_by_family": by_fam,
            "stress_by_family": self.by_family(traj, cls, step_m),
        }

    def by_family(self, traj: dict, cls: dict, step_m: torch.Tensor) -> dict:
        """Each family's validation row: fuel per km, the emergency-brake share, avoidable collisions (and
        IDM's fuel ratio and emergency share on the same scenarios, when it was driven)."""
        out = {}
        for f, idx in self.index.items():
            sub = {k: v[idx] for k, v in traj.items()}
            m = metrics_of(sub, self.env_cfg)
            steps = step_m[idx]
            out[f] = {
                "fuel_per_km_ml": m["fuel_per_km_ml"],
                "stalled": m["stalled_events"],
                "avoidable_collisions": int(cls["avoidable"][idx].sum()),
                "emergency_brake_frac": (
                    float(sub["emergency_brake"][steps].double().mean()) if "emergency_brake" in sub else None
                ),
            }
            if self.idm_rows is not None:
                b = self.idm_rows[f]
                out[f]["fuel_per_km_vs_idm"] = out[f]["fuel_per_km_ml"] / b["fuel_per_km_ml"]
                out[f]["emergency_brake_idm"] = b["emergency_brake_frac"]
        return out


class Validator:
    """The deterministic policies of a population's members on the validation events, in one env batch:
    Table-1 metrics against the validation humans, the reward per step (each member's own reward), the
    selection score, and the critic's bias (mean Q(s, a) minus the discounted return that followed,
    bootstrapped at the event end as in training)."""

    def __init__(
        self,
        es: EventSet,
        cfg,
        safety,
        agent,
        loc,
        scale,
        gamma: float,
        rewards: list | None = None,
    ):
        """``cfg``: the typed training config (its ``agent``, ``env``, ``reward``, ``val_stress`` and
        ``select_max_lag_pct``); ``rewards``: each member's reward (default: ``cfg.reward``, one member)."""
        self.es, self.cfg, self.safety, self.agent, self.gamma = es, cfg, safety, agent, gamma
        self.rewards = list(rewards) if rewards is not None else [cfg.reward]
        self.loc, self.scale = (loc, scale) if cfg.agent.obs_norm else (None, None)
        self.gap_max = float(cfg.agent.obs_gap_max)
        self.human = metrics_of(model_trajectories("human", es, cfg.env, cfg.reward), cfg.env)
        vs = cfg.val_stress
        self.stress = (
            StressValidation(vs, cfg.env, cfg.reward, safety, idm=cfg.idm)
            if vs is not None and vs.n_per_family
            else None
        )
        self.stress_penalty = float(vs.penalty) if vs is not None else 100.0
        self._nets = {}

    def __call__(self, snapshots: list | None = None) -> list[dict]:
        """The rows of each snapshot (member index, its exported actor's state, its critic's state; default:
        every member of the agent as it stands, with its exported actor, ``agent.export_actor``), in one
        batch; with ``agent.validate_both`` (a population of one) also the score, reward and fuel saving of
        the online actor (or, when the online actor is exported, of its Polyak-averaged target copy)."""
        snapshots = snapshots if snapshots is not None else [self.agent_snapshot(p) for p in range(self.agent.members)]
        actor, critic = self._stacked(snapshots)
        rewards = [self.rewards[p] for p, _, _ in snapshots]
        rows = self.evaluate(actor, rewards)
        for m, q in zip(rows, self.critic_bias([m.pop("traj") for m in rows], actor, critic)):
            m["q_bias"], m["q_return"] = q
        if not self.cfg.agent.validate_both:
            return rows
        ag = self.agent
        if ag.export != "online":
            ctx, tag = contextlib.nullcontext(), "online"
        elif ag.has_target_actor():
            ctx, tag = ag.loss.target_actor_network_params.to_module(ag.actor), "target"
        else:
            return rows
        with ctx:
            other = self.evaluate(ag.actor, rewards)
        for m, o in zip(rows, other):
            m.update({f"{tag}_{k}": o[k] for k in ("score", "reward_per_step", "fuel_saving_vs_human_pct")})
        return rows

    def agent_snapshot(self, p: int) -> tuple:
        """(p, member p's exported actor state, its critic's state) of the agent as it stands."""
        ag = self.agent
        return (p, member_state(ag.export_state(), p, ag.members), member_state(ag.critic_state(), p, ag.members))

    def _stacked(self, snapshots: list):
        k = len(snapshots)
        if k not in self._nets:  # one pair of k-member networks per population size met
            a, e, spec = self.cfg.agent, self.cfg.env, action_spec_of(self.cfg.env)
            width = ObsSpec.of(e).width
            critic = make_critic(a, width, spec.shape[-1], k).eval()  # (batch-normalised: the running stats)
            self._nets[k] = (make_actor(a, width, spec, k), critic)
        actor, critic = self._nets[k]
        actor.load_state_dict(stacked_state([s for _, s, _ in snapshots]))
        critic.load_state_dict(stacked_state([c for _, _, c in snapshots]))
        return actor, critic

    def evaluate(self, actor, rewards: list) -> list[dict]:
        """Each member's row: the validation events and the validation stress scenarios driven in one env
        batch where that costs less than two (``drive_together``)."""
        e, k = self.cfg.env, len(rewards)
        policy = make_policy(actor, self.loc, self.scale, self.gap_max, obs=ObsSpec.of(e), members=k)
        sets = {"val": self.es, **({"stress": self.stress.es} if self.stress is not None else {})}
        trajs = drive_together(
            lambda es: evaluate_policy(policy, es, one_batch(e, len(es)), list(rewards), safety=self.safety), sets, k
        )
        traj = trajs["val"]
        stress = [self.stress.rows(t) for t in split_replicas(trajs["stress"], k)] if "stress" in trajs else [None] * k
        rows = []
        for t, st in zip(split_replicas(traj, k), stress):
            m = compare_to_reference({"human": self.human, "policy": metrics_of(t, e)})["policy"]
            m["reward_per_step"] = reward_per_step(t)
            if st is not None:
                m.update(st)
            m["score"] = validation_score(m, self.cfg.select_max_lag_pct, self.stress_penalty)
            m["traj"] = t
            rows.append(m)
        return rows

    @torch.no_grad()
    def critic_bias(self, trajs: list, actor, critic) -> list[tuple[float, float]]:
        """For each member's trajectories: (mean of Q(s_t, a_t) - G_t, mean G_t) over every validation step,
        where G_t is the discounted return of the recorded rewards plus gamma^k Q(s_end, pi(s_end)) at the
        end (all members' critics in one batch)."""
        # the critic is trained on the applied command (the replay buffer's ``action``), not the realised one
        e, es, k = self.cfg.env, self.es, len(trajs)
        stack = lambda key: torch.stack([t[key] for t in trajs])  # noqa: E731  [k, N, T]
        v, gap, rel, r, acc = stack("v"), stack("gap"), stack("rel"), stack("reward"), stack("accel")
        a = stack("accel_cmd") if "accel_cmd" in trajs[0] else acc
        L = torch.stack([t["length"] for t in trajs])  # [k, N]
        _, N, T = v.shape
        a0 = es.initial_accel(e.dt)

        spec = ObsSpec.of(e)
        obs = torch.stack(
            [
                trajectory_observation(spec, v[i], gap[i], rel[i], acc[i], a0, es.td["v_lead"], e.dt, es.length)
                for i in range(k)
            ]
        ).float()
        obs = observe(obs, self.gap_max)  # what the critic was trained on
        if self.loc is not None:
            obs = (obs - self.loc) / self.scale
        q = self.q_values(critic, obs.reshape(k, N * T, -1), a.reshape(k, N * T, 1).float()).reshape(k, N, T)
        last = (L - 1).clamp_min(0)
        s_end = obs[torch.arange(k)[:, None], torch.arange(N)[None], last]  # [k, N, d]
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            a_end = actor(TensorDict({"observation": s_end}, [k, N])).get("action")
        g = self.q_values(critic, s_end, a_end)  # bootstrap at the event end (as the training target)
        G = torch.zeros(k, N, T)
        for t in range(T - 2, -1, -1):
            step = t <= L - 2
            g = torch.where(step, r[..., t].float() + self.gamma * g, g)
            G[..., t] = g
        mask = torch.arange(T)[None, None] < (L - 1)[..., None]
        return [(float((q[i] - G[i])[mask[i]].mean()), float(G[i][mask[i]].mean())) for i in range(k)]

    @staticmethod
    def q_values(critic, obs, act) -> torch.Tensor:
        """Q of a stacked critic ([k, M, d] observations and actions -> [k, M])."""
        td = TensorDict({"observation": obs, "action": act}, list(obs.shape[:-1]))
        return critic(td).get("state_action_value").mean(-1)  # (a distributional critic's atoms: their mean)
