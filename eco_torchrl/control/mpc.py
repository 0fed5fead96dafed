"""The MPC baseline of Zhu et al. (2020) and its eco variant, one batched OSQP problem per env step.

Formulation (from the authors' ``MPC_acc.ipynb`` in github.com/MeixinZhu/Velocity_control; the
defaults in ``conf/mpc/default.yaml`` are theirs unless noted):

- state x = (spacing s, relative speed r = v_lead - v, follower speed v), step dt = 0.1 s,
  horizon N = 10, the leader assumed to keep its current speed:
  s' = s + dt r - dt^2/2 u,  r' = r - dt u,  v' = v + dt u  (the env's trapezoid gap update);
- cost sum_{k=0..N} w_gap ((s_k - h v_k - d0)/gap_scale)^2 + w_rel (r_k/rel_scale)^2
  + sum_{k=1..N-1} w_jerk ((u_k - u_{k-1})/(dt jerk_scale))^2, with h = 1.2 s, d0 = 0 m,
  gap_scale = 10 m, rel_scale = 8 m/s, jerk_scale = 60 m/s^3, all weights 1;
- constraints u in [env.a_min, env.a_max] (theirs is +-3 m/s^2; here the bounds every model in
  the env has), s_k >= gap_min = 0 and 0 <= v_k <= v_max = 41 m/s for k = 1..N-1 (they constrain
  x_0..x_{N-1}; x_0 is given).  No jerk bound: jerk_scale only normalises the cost.

Departures, each needed to batch the events: the gap constraint is soft (slack s_k >= 0 with cost
slack_l1 s_k + slack_l2 s_k^2; an exact penalty, so the solution is the hard-constrained one
whenever that is feasible).  With a hard constraint one infeasible event (a lead braking harder
than a_min can follow) would make the whole block-diagonal problem infeasible; the authors'
per-event loop fell back to u = 0 there.  Steps where the slack is used are counted
(``mpc_gap_slack_steps``).  ``jerk_prev=true`` also penalises u_0 - a_prev (a_prev estimated from
the last speed change); off by default, as in their code.

Preview (``mpc.preview_s``, a V2V message of the leader's next seconds): the leader's speeds
vl_k over the horizon replace the constant-speed assumption, as offsets dr_k = vl_k - vl_0 added to
the relative speed, r_k = r0 + dr_k - dt L_k u, and their trapezoid d_k to the spacing (affine in
the state, so the QP's matrices stay the same: only q and the gap rows' bounds move). Beyond the
preview the last previewed speed is held; past the event's end, the last recorded one
(``physics.observation.lead_preview``). ``mpc.preview_noise`` adds a forecast error.

Eco variant (``mpc=eco``): + w_fuel sum_{k=0..N-1} F(v_k, u_k), F the convex VT-Micro surrogate of
``fuel_surrogate`` with its coefficients frozen at the current speed v_0 and c0 linearised there:
c0(v0) + c0'(v0) (v_k - v0) + c1(v0) u_k + c2(v0) u_k+ + c3(v0) u_k+^2, convex in the decision
variables (u_k+ via an auxiliary p_k >= u_k, p_k >= 0).

Batching: the condensed QP (decision variables u_0..u_{N-1} and the slacks; the states are affine
in them) has the same Hessian and constraint matrix for every event; only q, l, u depend on the
state.  All B events of an env step are one block-diagonal OSQP problem, set up once (the eco
variant also updates the Hessian values: c3 depends on the speed) and warm-started from the
previous step.  OSQP's status is global: if it is not solved, every event of that step falls back
to a safe action (a_min when closing in, else 0), counted in ``mpc_solver_failures``.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from scipy import sparse
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..params import MPCParams
from ..physics.metrics import valid_mask
from ..physics.observation import lead_preview, preview_noise_std
from .fuel_surrogate import fit_fuel_surrogate


class _Blocks:
    """The condensed per-event QP: fixed matrices and the state-dependent vectors."""

    def __init__(self, p: MPCParams, a_min: float, a_max: float, dt: float):
        N, Ts, h = p.horizon, dt, p.headway
        self.p, self.N, self.dt, self.a_min, self.a_max = p, N, dt, a_min, a_max
        self.eco = p.w_fuel > 0
        self.ns = N - 1  # soft gap rows, k = 1..N-1
        self.nz = N + self.ns + (N if self.eco else 0)
        k = np.arange(N + 1)[:, None]
        j = np.arange(N)[None, :]
        L = (j < k).astype(float)  # v_k = v0 + dt L_k u
        M = np.where(j < k, k - 1 - j + 0.5, 0.0)  # s_k = s0 + k dt r0 - dt^2 M_k u
        Ge = -(Ts**2) * M - h * Ts * L  # spacing error e_k = e0_k + Ge_k u
        Hr = -Ts * L  # r_k = r0 + Hr_k u
        Cxe = np.concatenate(
            [np.ones_like(k, dtype=float), k * Ts, -h * np.ones_like(k, dtype=float)], 1
        )  # e0 = Cxe (s0, r0, v0) - d0
        Cxr = np.tile([0.0, 1.0, 0.0], (N + 1, 1))
        D = np.zeros((N - 1 + int(p.jerk_prev), N))
        for i in range(1, N):
            D[i - 1, i], D[i - 1, i - 1] = 1.0, -1.0
        if p.jerk_prev:
            D[-1, 0] = 1.0
        we, wr, wj = p.w_gap / p.gap_scale**2, p.w_rel / p.rel_scale**2, p.w_jerk / (Ts * p.jerk_scale) ** 2
        Puu = 2 * (we * Ge.T @ Ge + wr * Hr.T @ Hr + wj * D.T @ D)
        self.Qx = 2 * (we * Ge.T @ Cxe + wr * Hr.T @ Cxr)  # [N, 3]: q_u = Qx (s0, r0, v0) + q_c
        self.Qd = (2 * we * Ge.T, 2 * wr * Hr.T)  # [N, N + 1] each: q_u += Qd_e d + Qd_r dr (the preview)
        self.q_c = -2 * we * p.standstill * Ge.sum(0)
        self.q_aprev = np.zeros(N)
        if p.jerk_prev:
            self.q_aprev[0] = -2 * wj
        P = np.zeros((self.nz, self.nz))
        P[:N, :N] = Puu
        iS = slice(N, N + self.ns)
        P[iS, iS] = 2 * p.slack_l2 * np.eye(self.ns)
        if self.eco:
            iP = slice(N + self.ns, self.nz)
            P[iP, iP] = np.eye(N)  # placeholder, set per event (2 w_fuel c3(v0))
            self.fuel = fit_fuel_surrogate(p.fuel_v_max, a_min, a_max, p.fuel_deg)
            self.Lsum = L[:N].sum(0)  # sum_k (v_k - v0)/dt over k = 0..N-1, per u_j
        self.P = np.triu(P)
        # constraints, rows: u bounds; soft gap (k = 1..N-1); slack >= 0; speed (k = 1..N-1); eco: p >= u, p >= 0
        rows = []
        Z = lambda r, c: np.zeros((r, c))  # noqa: E731
        rows.append(np.hstack([np.eye(N), Z(N, self.nz - N)]))
        gap_rows = np.hstack([-(Ts**2) * M[1:N], np.eye(self.ns), Z(self.ns, self.nz - N - self.ns)])
        rows.append(gap_rows)
        rows.append(np.hstack([Z(self.ns, N), np.eye(self.ns), Z(self.ns, self.nz - N - self.ns)]))
        rows.append(np.hstack([Ts * L[1:N], Z(N - 1, self.nz - N)]))
        if self.eco:
            rows.append(np.hstack([-np.eye(N), Z(N, self.ns), np.eye(N)]))
            rows.append(np.hstack([Z(N, N + self.ns), np.eye(N)]))
        self.A = np.vstack(rows)
        self.m = self.A.shape[0]
        self.kTs = np.arange(1, N) * Ts

    def vectors(self, s0, r0, v0, a_prev, dr=None):
        """q [B, nz], l and u [B, m], and (eco) the per-event Hessian diagonal 2 w_fuel c3(v0) [B, N].
        ``dr`` [B, N + 1]: the preview's leader speed offsets vl_k - vl_0 (None: the leader keeps its speed)."""
        B, N, ns, p = s0.shape[0], self.N, self.ns, self.p
        X = np.stack([s0, r0, v0], 1)
        q = np.zeros((B, self.nz))
        q[:, :N] = X @ self.Qx.T + self.q_c + a_prev[:, None] * self.q_aprev
        d = np.zeros((B, N + 1))
        if dr is not None:  # the spacing the leader's preview adds: trapezoid of dr
            d[:, 1:] = np.cumsum(0.5 * self.dt * (dr[:, :-1] + dr[:, 1:]), 1)
            q[:, :N] += d @ self.Qd[0].T + dr @ self.Qd[1].T
        q[:, N : N + ns] = p.slack_l1
        inf = np.inf
        lo = [
            np.full((B, N), self.a_min),
            p.gap_min - s0[:, None] - self.kTs * r0[:, None] - d[:, 1:N],
            np.zeros((B, ns)),
            np.broadcast_to(-v0[:, None], (B, N - 1)),
        ]
        hi = [
            np.full((B, N), self.a_max),
            np.full((B, ns), inf),
            np.full((B, ns), inf),
            np.broadcast_to(p.v_max - v0[:, None], (B, N - 1)),
        ]
        pdiag = None
        if self.eco:
            c = self.fuel.coeffs(v0)  # [B, 4]
            w = p.w_fuel
            q[:, :N] += w * (c[:, 1:2] + self.fuel.dc0_dv(v0)[:, None] * self.dt * self.Lsum)
            q[:, N + ns :] = w * c[:, 2:3]
            pdiag = np.repeat(2 * w * c[:, 3:4], N, 1)
            lo += [np.zeros((B, N)), np.zeros((B, N))]
            hi += [np.full((B, N), inf), np.full((B, N), inf)]
        return q, np.concatenate(lo, 1), np.concatenate(hi, 1), pdiag


class BatchedMPC:
    """B copies of the QP as one block-diagonal OSQP problem (built on the first call for B)."""

    def __init__(self, p: MPCParams, a_min: float, a_max: float, dt: float):
        try:
            import osqp  # noqa: F401  # optional: the mpc extra (osqp)
        except ImportError:
            raise ValueError("mpc: needs the osqp package (pip install -e '.[mpc]')") from None
        self.blk = _Blocks(p, a_min, a_max, dt)
        self.p = p
        self._B = None
        self.stats = {"steps": 0, "block_solves": 0, "failures": 0, "slack_steps": 0, "iterations": 0, "solve_s": 0.0}

    def _setup(self, B: int, q, lo, hi, pdiag):
        import osqp  # optional: the mpc extra (osqp)

        blk = self.blk
        nz = blk.nz
        pr, pc = np.nonzero(blk.P)
        if blk.eco:  # the eco Hessian diagonal entries are always in the pattern
            extra = np.arange(blk.N + blk.ns, nz)
            pairs = set(zip(pr.tolist(), pc.tolist())) | {(i, i) for i in extra.tolist()}
            pr, pc = (np.array(x) for x in zip(*sorted(pairs)))
        self._pvals = blk.P[pr, pc].copy()
        self._pdiag_pos = np.nonzero((pr == pc) & (pr >= blk.N + blk.ns))[0] if blk.eco else None
        off = (np.arange(B) * nz)[:, None]
        rows, cols = (pr[None, :] + off).ravel(), (pc[None, :] + off).ravel()
        marker = sparse.coo_matrix(
            (np.arange(1, rows.size + 1, dtype=float), (rows, cols)), shape=(B * nz, B * nz)
        ).tocsc()
        self._perm = marker.data.astype(np.int64) - 1  # CSC slot -> (block, entry) in row-major order
        self._Pcsc = marker
        self._Pcsc.data = self._pdata(B, pdiag)
        A = sparse.kron(sparse.identity(B, format="csc"), sparse.csc_matrix(blk.A), format="csc")
        self.solver = osqp.OSQP()
        self.solver.setup(
            P=self._Pcsc,
            q=q.ravel(),
            A=A,
            l=lo.ravel(),
            u=hi.ravel(),
            verbose=False,
            eps_abs=self.p.eps_abs,
            eps_rel=self.p.eps_rel,
            max_iter=self.p.max_iter,
            polishing=self.p.polish,
            warm_starting=True,
            adaptive_rho_interval=25,
        )  # fixed: the default adapts on wall time (not deterministic)
        self._ok = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
        self._B = B

    def _pdata(self, B: int, pdiag) -> np.ndarray:
        vals = np.tile(self._pvals, (B, 1))
        if pdiag is not None:
            vals[:, self._pdiag_pos] = pdiag
        return vals.ravel()[self._perm]

    def solve(self, v, gap, rel, a_prev=None, dr=None):
        """First actions [B] (float64), failed [B] bool, slack used [B] bool, for states as numpy [B];
        ``dr`` [B, N + 1] the leader's previewed speed offsets (``_Blocks.vectors``)."""
        v, gap, rel = (np.asarray(x, dtype=np.float64) for x in (v, gap, rel))
        B = v.shape[0]
        a_prev = np.zeros(B) if a_prev is None else np.asarray(a_prev, dtype=np.float64)
        q, lo, hi, pdiag = self.blk.vectors(gap, rel, v, a_prev, dr)
        t0 = time.perf_counter()
        if self._B != B:
            self._setup(B, q, lo, hi, pdiag)
        else:
            kw = {"Px": self._pdata(B, pdiag)} if pdiag is not None else {}
            self.solver.update(q=q.ravel(), l=lo.ravel(), u=hi.ravel(), **kw)
        res = self.solver.solve(raise_error=False)
        self.stats["solve_s"] += time.perf_counter() - t0
        self.stats["iterations"] += int(res.info.iter)
        x = None if res.x is None else np.asarray(res.x).reshape(B, self.blk.nz)
        ok = res.info.status_val in self._ok and x is not None and bool(np.isfinite(x).all())
        if ok:
            a = np.clip(x[:, 0], self.blk.a_min, self.blk.a_max)
            slack = x[:, self.blk.N : self.blk.N + self.blk.ns].max(1) > 1e-3
            failed = np.zeros(B, dtype=bool)
        else:  # safe fallback: brake when closing in, else hold the speed
            a = np.where(rel < 0, self.blk.a_min, 0.0)
            slack = np.zeros(B, dtype=bool)
            failed = np.ones(B, dtype=bool)
        st = self.stats
        st["steps"] += 1
        st["block_solves"] += B
        st["failures"] += int(failed.sum())
        st["slack_steps"] += int(slack.sum())
        return a, failed, slack


class MPCPolicy(TensorDictModuleBase):
    """The MPC as a TensorDict policy: reads the raw ``state`` = (v, gap, rel) [B, 3] (and ``t``,
    ``event``), writes ``action`` [B, 1].  Runs through the batched env like IDM, behind the safety
    filter like every model.  ``n_events``/``T``: record solver failures and slack use per
    (event, step), so that counts cover each event's steps once (idle eval slots re-drive event 0).
    ``lead`` (v_lead [n_events, T], length [n_events]): the events' leaders, which ``p.preview_s`` > 0
    needs (the preview is read from them at each slot's event and step)."""

    in_keys = ["state", "t", "event"]
    out_keys = ["action"]

    def __init__(
        self,
        p: MPCParams,
        a_min: float,
        a_max: float,
        dt: float = 0.1,
        n_events: int | None = None,
        T: int | None = None,
        lead: tuple | None = None,
    ):
        super().__init__()
        self.p, self.dt = p, dt
        self.mpc = BatchedMPC(p, a_min, a_max, dt)
        self.preview_steps = min(int(round(p.preview_s / dt)), p.horizon)  # look-aheads the horizon reads
        if p.preview_s > 0 and lead is None:
            raise ValueError(
                "mpc.preview_s: the preview needs the events' leader trajectories (drive it on an event set)"
            )
        self.lead = None if lead is None else (lead[0].to(torch.float64), lead[1])
        self._noise_rng = np.random.default_rng(p.preview_seed)
        self._v_last = None
        self.progress_every = 0  # > 0: print a progress line every that many env steps
        self._t0 = time.perf_counter()
        self.flags = None
        if n_events is not None:
            self.flags = {k: torch.zeros(n_events, T, dtype=torch.bool) for k in ("failed", "slack")}

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        s = td.get("state")
        sn = s.detach().to("cpu", torch.float64).numpy()
        t = td.get("t").reshape(-1).cpu().numpy()
        v = sn[:, 0]
        a_prev = None
        if self.p.jerk_prev:
            a_prev = np.zeros_like(v)
            if self._v_last is not None and self._v_last.shape == v.shape:
                a_prev = np.where(t > 0, (v - self._v_last) / self.dt, 0.0)
            self._v_last = v.copy()
        a, failed, slack = self.mpc.solve(v, sn[:, 1], sn[:, 2], a_prev, self._preview(td))
        st = self.mpc.stats
        if self.progress_every and st["steps"] % self.progress_every == 0:
            print(
                f"[eco_torchrl] {self.p.name}: env step {st['steps']}, {time.perf_counter() - self._t0:.1f} s, "
                f"{st['failures']} solver failures",
                flush=True,
            )
        if self.flags is not None and "event" in td.keys():
            ev = td.get("event").reshape(-1).cpu()
            tt = torch.as_tensor(t).clamp_max(self.flags["failed"].shape[1] - 1)
            self.flags["failed"][ev, tt] = torch.from_numpy(failed)
            self.flags["slack"][ev, tt] = torch.from_numpy(slack)
        td.set("action", torch.as_tensor(a, dtype=s.dtype, device=s.device).unsqueeze(-1))
        return td

    def _preview(self, td: TensorDictBase):
        """[B, N + 1] the leader's previewed speed offsets vl_k - vl_0 over the horizon (None without a
        preview): the true future (``lead_preview``), plus the forecast error, the last point held."""
        K = self.preview_steps
        if K == 0:
            return None
        ev, t = td.get("event").reshape(-1).cpu(), td.get("t").reshape(-1).cpu()
        steps = torch.arange(K + 1)
        vl = lead_preview(self.lead[0], self.lead[1], ev, t, steps).numpy()
        if self.p.preview_noise > 0:
            std = preview_noise_std(steps, self.dt, self.p.preview_noise).numpy()
            vl = vl + self._noise_rng.standard_normal(vl.shape) * std
        dr = vl - vl[:, :1]
        return np.concatenate([dr, np.repeat(dr[:, -1:], self.p.horizon - K, 1)], 1)

    def summary(self, length: torch.Tensor | None = None) -> dict:
        """Counts for metrics.json: solver failures and gap-slack steps (per event step when
        recorded), OSQP iterations and wall time per env step."""
        st = self.mpc.stats
        out = {"mpc_env_steps": st["steps"], "mpc_iterations_mean": st["iterations"] / max(st["steps"], 1)}
        if self.flags is not None and length is not None:
            T = self.flags["failed"].shape[1]
            step_mask = valid_mask(length - 1, T)
            out["mpc_solver_failures"] = int(self.flags["failed"][step_mask].sum())
            out["mpc_gap_slack_steps"] = int(self.flags["slack"][step_mask].sum())
        else:
            out["mpc_solver_failures"] = st["failures"]
            out["mpc_gap_slack_steps"] = st["slack_steps"]
        return out


def mpc_policy(p: MPCParams, env_cfg, events=None) -> MPCPolicy:
    """The controller with the env's action bounds and step; ``events``: record per-event flags, and
    the leaders a preview reads."""
    n, T = (len(events), int(events.td["v"].shape[1])) if events is not None else (None, None)
    lead = (events.td["v_lead"], events.length) if events is not None else None
    return MPCPolicy(p, float(env_cfg.a_min), float(env_cfg.a_max), float(env_cfg.dt), n, T, lead)
