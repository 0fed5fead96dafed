"""IDM calibration (python -m eco_torchrl.calibrate): population batching, both methods, outputs, errors."""

import json
from pathlib import Path

import pytest
import torch
from conftest import typed_config

from eco_torchrl.apps.calibrate import load_idm, main, run
from eco_torchrl.control.calibration import CalibrateOptions, event_errors, objective
from eco_torchrl.data import from_arrays
from eco_torchrl.params import IDMParams
from eco_torchrl.physics.idm import idm_acceleration, simulate

ROOT = Path(__file__).resolve().parent.parent
ENV = typed_config("calibrate").env


def _idm_events(p: IDMParams, n=6, T=150, seed=0):
    """Followers that ARE an IDM driver with ``p`` (the env's update) behind varying leads."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(T, dtype=torch.float64) * 0.1
    v_lead = 9 + 2 * torch.sin(2 * torch.pi * t[None] / (8 + 4 * torch.rand(n, 1, generator=g, dtype=torch.float64)))
    gap0 = 12 + 4 * torch.rand(n, generator=g, dtype=torch.float64)
    out = simulate(
        gap0,
        v_lead[:, 0].clone(),
        v_lead,
        torch.full((n,), T),
        lambda v, s, r: idm_acceleration(v, s, r, p),
        dt=ENV.dt,
        v_min=ENV.v_min,
        a_min=ENV.a_min,
        a_max=ENV.a_max,
        gap_update=ENV.gap_update,
    )
    arrs = [torch.stack([out["gap"][i], out["v"][i], out["rel"][i], v_lead[i]], -1).numpy() for i in range(n)]
    return from_arrays(arrs, [f"idm[{i}]" for i in range(n)], "idm-made", min_length=2)


def test_population_batch_equals_one_by_one():
    es = _idm_events(IDMParams())
    P = torch.stack(
        [IDMParams().tensor(dtype=torch.float64), IDMParams(T=1.6, a=1.2, s0=2.5).tensor(dtype=torch.float64)]
    )
    batched = event_errors(P, es, ENV)
    for k in range(2):
        one = event_errors(P[k : k + 1], es, ENV)
        for key in ("gap_rmse", "v_rmse"):
            assert torch.allclose(
                batched[key][k], one[key][0], rtol=0, atol=1e-12
            )  # float64 RMSEs; the batch only reorders their sums
    assert batched["gap_rmse"][0].max() < 1e-9  # the generating parameters reproduce the events exactly
    assert batched["gap_rmse"][1].min() > 0.1


def test_collision_is_penalised():
    err = {
        "gap_nrmse": torch.tensor([[0.1, 0.1]]),
        "v_nrmse": torch.tensor([[0.0, 0.0]]),
        "collided": torch.tensor([[False, True]]),
    }
    assert objective(err, 1.0, 10.0).item() == pytest.approx(0.1 + 5.0)


def _cfg(tmp_path, *extra):
    return typed_config(
        "calibrate",
        [
            "data.n_events=24",
            "calibrate.generations=3",
            "calibrate.population=8",
            "calibrate.iterations=6",
            f"calibrate.out={tmp_path / 'fit.yaml'}",
            *extra,
        ],
    )


@pytest.mark.parametrize("method", ["cmaes", "gradient"])
def test_both_methods_improve_on_the_start_and_write_outputs(tmp_path, method):
    if method == "cmaes":
        pytest.importorskip(
            "cmaes", reason="calibrate.method=cmaes needs the cmaes package (pip install '.[calibrate]')"
        )
    # start far from the literature parameters so that there is something to gain
    cfg = _cfg(tmp_path, f"calibrate.method={method}", "idm.T=2.2", "idm.a=0.4")
    r = run(cfg, tmp_path / "run", log=lambda *_: None)
    assert r["errors"]["train"]["objective"] < r["literature_errors"]["train"]["objective"] - 1e-3
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["method"] == method and set(m["errors"]) == {"train", "val", "test"} and m["fit_seconds"] > 0
    p = load_idm(str(tmp_path / "fit.yaml"))
    assert p.T == pytest.approx(m["params"]["T"], rel=1e-5)  # the YAML file writes 6 significant digits
    assert "python -m eco_torchrl.calibrate" in (tmp_path / "fit.yaml").read_text()
    lo, hi = cfg.calibrate.bounds["T"]
    assert lo <= p.T <= hi


def test_cmaes_is_seeded(tmp_path):
    pytest.importorskip("cmaes", reason="calibrate.method=cmaes needs the cmaes package (pip install '.[calibrate]')")
    a = run(_cfg(tmp_path / "a"), tmp_path / "a" / "run", log=lambda *_: None)["params"]
    b = run(_cfg(tmp_path / "b"), tmp_path / "b" / "run", log=lambda *_: None)["params"]
    assert a == b


def test_gradient_recovers_a_known_driver():
    """Events made by an IDM driver: the gradient method moves towards its parameters."""
    from eco_torchrl.control.calibration import fit_gradient

    truth = IDMParams(T=1.5, a=1.2, s0=2.0)
    es = _idm_events(truth, n=4, T=100)
    opts = typed_config("calibrate", ["calibrate.iterations=25", "calibrate.lr=0.1"]).calibrate
    start = IDMParams(T=1.0, a=1.2, s0=2.0).tensor(dtype=torch.float64)
    best, hist = fit_gradient(es, ENV, opts, start, log=lambda *_: None)
    assert hist[-1]["objective"] < 0.3 * hist[0]["objective"]
    assert abs(best[1].item() - 1.5) < abs(1.0 - 1.5) / 2


def test_bad_config_fails_with_one_line(tmp_path, capsys):
    assert main(["calibrate.method=genetic"]) == 2
    assert capsys.readouterr().err.strip() == "error: calibrate.method: must be one of cmaes, gradient, got 'genetic'"
    assert main(["calibrate.bounds.s0=[3,1]"]) == 2
    assert capsys.readouterr().err.startswith("error: calibrate.bounds.s0:")
    assert main(["calibrate.nope=1"]) == 2
    assert capsys.readouterr().err.strip() == "error: calibrate.nope: no such key"

    with pytest.raises(ValueError, match="calibrate.bounds: needs exactly the keys"):  # a rule of its class
        CalibrateOptions(bounds={"v0": [1, 2]}).rules("calibrate.")


@pytest.mark.slow
def test_evaluate_adds_the_extra_idm_row(tmp_path, capsys):
    from eco_torchrl.apps.evaluate import compare_models
    from eco_torchrl.data import build_splits

    (tmp_path / "mine.yaml").write_text("v0: 30\nT: 1.4\na: 1.0\nb: 1.5\ndelta: 4\ns0: 2\n")
    mine = str(tmp_path / "mine.yaml")
    cfg = typed_config("evaluate", ["data.n_events=30", f"idm_extra=[{mine}]"])
    sp = build_splits(cfg.data)
    m = compare_models(cfg, sp, sp.test, ["human", "idm"], idm_extra=cfg.idm_extra)
    assert set(m["models"]) == {"human", "idm", f"idm:{mine}"}
    assert m["models"]["idm"]["fuel_total_l"] != m["models"][f"idm:{mine}"]["fuel_total_l"]
    with pytest.raises(SystemExit) as e:
        compare_models(typed_config("evaluate", ["data.n_events=30"]), sp, sp.test, ["human"], idm_extra=["nope"])
    assert e.value.code == 2 and capsys.readouterr().err.startswith("error: idm_extra: no IDM config 'nope'")


def test_simulate_broadcasts_over_a_population_and_is_differentiable():
    g = torch.Generator().manual_seed(1)
    N, T = 5, 80
    v_lead = 8 + torch.rand(N, T, generator=g, dtype=torch.float64).cumsum(-1) * 0.01
    length = torch.tensor([80, 60, 40, 80, 20])
    P = torch.stack([IDMParams().tensor(dtype=torch.float64), IDMParams(T=1.8, delta=4.0).tensor(dtype=torch.float64)])
    P.requires_grad_(True)
    gap0, v0 = torch.full((N,), 15.0, dtype=torch.float64), v_lead[:, 0].clone()
    kw = dict(dt=0.1, v_min=0.01, a_min=-2.0, a_max=2.0)
    pop = simulate(
        gap0.expand(2, N),
        v0.expand(2, N),
        v_lead,
        length,
        lambda v, s, r: idm_acceleration(v, s, r, P[:, None, :]),
        **kw,
    )
    assert pop["gap"].shape == (2, N, T) and pop["collided"].shape == (2, N)
    for k in range(2):
        one = simulate(
            gap0, v0, v_lead, length, lambda v, s, r, k=k: idm_acceleration(v, s, r, IDMParams.from_tensor(P[k])), **kw
        )
        assert torch.allclose(
            pop["gap"][k], one["gap"], rtol=0, atol=1e-12
        )  # float64, 300 steps of u64-sized differences from the batch's vector lanes
    assert (pop["gap"][:, 4, 20:] == pop["gap"][:, 4, 19:20]).all()  # padded past the event's length
    pop["gap"].sum().backward()
    assert torch.isfinite(P.grad).all() and P.grad[:, 1].abs().min() > 0  # d gap / d T
