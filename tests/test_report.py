import csv
import json

import pytest

from eco_torchrl.apps.report import main
from eco_torchrl.report.runs import group, setting_of
from eco_torchrl.report.tradeoff import pareto_front

MKEYS = (
    "fuel_per_km_saving_vs_human_pct",
    "distance_gap_vs_human_pct",
    "fuel_mean",
    "fuel_median",
    "headway_median",
    "jerk_median",
    "ttc_median",
)


def _metrics(saving, jerk=1.0):
    m = {k: 1.0 for k in MKEYS}
    m.update(fuel_saving_vs_human_pct=saving, jerk_median=jerk, collisions=0)
    return m


def _run(d, name, saving, overrides=(), jerk=1.0, refs=False):
    r = d / name
    (r / ".hydra").mkdir(parents=True)
    (r / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    models = {"ecofollower": _metrics(saving, jerk)}
    if refs:
        models.update(human=_metrics(0.0, 2.0), idm=_metrics(5.0, 0.5))
    (r / "metrics.json").write_text(json.dumps({"data": "synthetic", "n_events": 3, "models": models}))


def test_report_aggregates(tmp_path, capsys):
    _run(tmp_path, "0", 10.0, ["seed=0"])
    _run(tmp_path, "1", 20.0, ["seed=1"])
    out = tmp_path / "summary.md"
    assert main([str(tmp_path), "--out", str(out)]) == 0
    text = out.read_text()
    assert "2 runs" in text and "seed=1" in text
    mean_row = [ln for ln in text.splitlines() if ln.startswith("| **mean**")][0]
    assert "15.000" in mean_row


def test_setting_drops_seed_only():
    assert setting_of(["seed=3", "reward.w_fuel=2", "+data.n_events=9"]) == "+data.n_events=9 reward.w_fuel=2"
    assert setting_of(["seed=3", "threads=1", "logger=none", "logger.progress=false"]) == "(defaults)"


def test_multirun_grouped_failed_listed_plots_written(tmp_path):
    mr = tmp_path / "multirun"
    mr.mkdir()
    (mr / "multirun.yaml").write_text("hydra: {}\n")
    _run(mr, "0", 10.0, ["reward.w_fuel=1", "seed=0"], jerk=1.0, refs=True)
    _run(mr, "1", 14.0, ["reward.w_fuel=1", "seed=1"], jerk=1.2, refs=True)
    _run(mr, "2", 30.0, ["reward.w_fuel=4", "seed=0"], jerk=3.0, refs=True)
    (mr / "3" / ".hydra").mkdir(parents=True)  # crashed: overrides, no metrics.json
    (mr / "3" / ".hydra" / "overrides.yaml").write_text("- reward.w_fuel=4\n- seed=1\n")
    (mr / "3" / "last.pt").write_bytes(b"")
    (mr / "4").mkdir()  # never started: not even .hydra
    assert main([str(mr)]) == 0
    text = (mr / "summary.md").read_text()
    assert "FAILED/UNFINISHED jobs (2" in text and "reward.w_fuel=4 seed=1" in text and "resume=" in text
    rows = list(csv.DictReader((mr / "summary.csv").read_text().splitlines()))
    s = {r["setting"]: r for r in rows if r["kind"] != "job"}
    g1 = s["reward.w_fuel=1"]
    assert g1["n"] == "2" and float(g1["fuel_saving_vs_human_pct_mean"]) == pytest.approx(12.0)
    assert float(g1["fuel_saving_vs_human_pct_std"]) == pytest.approx(
        2.8284271, rel=1e-6
    )  # a CSV number with 8 significant digits
    assert s["reward.w_fuel=4"]["n"] == "1" and s["human"]["kind"] == "reference" and s["idm"]["n"] == "3"
    assert sum(r["status"] == "FAILED/UNFINISHED" for r in rows) == 2
    # S1 (w_fuel=1): saving 12, jerk 1.1; S2 (w_fuel=4): 30, 3.0; idm: 5, 0.5; human: 0, 2.0 (dominated)
    assert "Pareto front, fuel saving vs jerk: idm, S1, S2" in text
    for name in ("jerk", "headway", "ttc"):
        assert (mr / f"tradeoff_{name}.png").stat().st_size > 1000


def test_only_failed_jobs_still_reported(tmp_path):
    (tmp_path / "0" / ".hydra").mkdir(parents=True)
    assert main([str(tmp_path)]) == 0
    assert "FAILED/UNFINISHED" in (tmp_path / "summary.md").read_text()


def test_missing_dir_is_one_line_error(tmp_path, capsys):
    assert main([str(tmp_path / "nope")]) == 2 and capsys.readouterr().err.startswith("error: dirs:")


def test_pareto_front():
    pts = [(1.0, 10.0), (2.0, 20.0), (2.0, 5.0), (0.5, 1.0), (float("nan"), 99.0)]
    assert pareto_front(pts, x_smaller_better=True) == [0, 1, 3]
    assert pareto_front(pts, x_smaller_better=False) == [1]


def test_group_std_zero_for_one_run():
    g = group([{"overrides": "seed=0", **_metrics(7.0)}])[0]
    assert g["n"] == 1 and g["fuel_saving_vs_human_pct_std"] == 0.0


def test_figures_on_synthetic(tmp_path):
    from eco_torchrl.report.figures import FIGS

    out = tmp_path / "fig"
    assert main(["figures", "data=synthetic", "data.n_events=30", "--out", str(out)]) == 0
    for f in ["fig1_data.png", "fig6_event.png", *FIGS.values()]:
        assert (out / f).stat().st_size > 1000, f
    rep = (out / "report.md").read_text()
    assert "| human |" in rep and "| idm |" in rep and "![" in rep and "fig6_event.png" in rep


def test_figures_shared_bins_and_masks():
    import torch
    from omegaconf import OmegaConf

    from eco_torchrl.report.figures import indicator_series, shared_bins

    np = pytest.importorskip("numpy")
    b = shared_bins([np.array([0.0, 1.0]), np.array([2.0, 10.0])], (0, 100), n=10)
    assert b[0] == 0.0 and b[-1] == 10.0 and len(b) == 11
    traj = {
        "v": torch.tensor([[0.5, 5.0, 5.0, 9.0]]),
        "gap": torch.tensor([[10.0, 10.0, 10.0, 10.0]]),
        "rel": torch.tensor([[-1.0, -2.0, 1.0, 0.0]]),
        "accel": torch.tensor([[0.0, 1.0, 0.0, 0.0]]),
        "length": torch.tensor([3]),
    }
    s = indicator_series(traj, OmegaConf.create({"dt": 0.1}))
    assert (
        torch.isnan(s["ttc"][0, 0]) and s["ttc"][0, 1] == 5.0 and torch.isnan(s["ttc"][0, 2])
    )  # standing; falling back
    assert torch.isnan(s["headway"][0, 3]) and s["headway"][0, 1] == 2.0  # past the event's end
    assert torch.isnan(s["jerk"][0, 0]) and s["jerk"][0, 1] == pytest.approx(10.0) and torch.isnan(s["jerk"][0, 2])
    assert torch.isfinite(s["fuel"][0, :2]).all() and torch.isnan(s["fuel"][0, 2])


def test_figures_bad_run_dir(tmp_path, capsys):
    assert main(["figures", str(tmp_path)]) == 2 and capsys.readouterr().err.startswith("error: target:")


@pytest.mark.parametrize(
    "bad, key", [(["data=nosuch"], "error: data: no option 'nosuch'"), (["data.n_events=-1"], "error: data.n_events")]
)
def test_figures_bad_overrides(bad, key, capsys):
    assert main(["figures", *bad]) == 2 and capsys.readouterr().err.startswith(key)


def test_short_labels_drop_what_every_setting_shares():
    from eco_torchrl.report.tradeoff import short_labels

    assert short_labels(["data=ngsim reward.w_fuel=0", "data=ngsim reward.w_fuel=2", "data=ngsim"]) == [
        "w_fuel=0",
        "w_fuel=2",
        "defaults",
    ]
    assert short_labels(["reward.w_fuel=1 reward.w_ttc=0", "reward.w_fuel=0"]) == ["w_fuel=1 w_ttc=0", "w_fuel=0"]
    assert short_labels(["reward.w_fuel=1 reward.w_headway=0.5", "a=1"]) == ["w_fuel=1 w_headway=0.5", "a=1"]


def test_training_rows_give_best_final_and_decay(tmp_path):
    """A training run's metrics.json carries its validation curve: the report gives the best and
    the final validation score, their difference, and the wall time from timing.json."""
    for seed, (best, final) in enumerate([(0.40, 0.38), (0.41, 0.41)]):
        _run(tmp_path, str(seed), 10.0, [f"seed={seed}"])
        f = tmp_path / str(seed) / "metrics.json"
        m = json.loads(f.read_text())
        m["training"] = {"best_val_score": best, "best_episode": 500, "validation": [{"score": best}, {"score": final}]}
        f.write_text(json.dumps(m))
        (tmp_path / str(seed) / "timing.json").write_text(json.dumps({"update": 100.0, "collect": 20.0 + seed}))
    assert main([str(tmp_path)]) == 0
    row = [
        ln for ln in (tmp_path / "summary.md").read_text().split("## Training")[1].splitlines() if ln.startswith("| S1")
    ][0]
    assert "0.4050 ± 0.0071" in row and "0.3950 ± 0.0212" in row and "-0.0100 ± 0.0141" in row and "120 ± 1" in row


def test_a_setting_that_lags_is_kept_off_the_pareto_front(tmp_path):
    _run(tmp_path, "0", 20.0, ["reward.w_fuel=1", "seed=0"], jerk=1.0, refs=True)
    _run(tmp_path, "1", 60.0, ["reward.w_fuel=9", "seed=0"], jerk=0.1)  # saves more, smoother ... by lagging
    f = tmp_path / "1" / "metrics.json"
    m = json.loads(f.read_text())
    m["models"]["ecofollower"]["distance_gap_vs_human_pct"] = -20.0
    f.write_text(json.dumps(m))
    assert main([str(tmp_path)]) == 0
    text = (tmp_path / "summary.md").read_text()
    assert "Pareto front, fuel saving vs jerk: idm, S1" in text  # S2 (w_fuel=9) dominates but lags


def _seeded(d, name, saving, seed, setting):
    _run(d, name, saving, [f"seed={seed}", *setting])
    m = json.loads((d / name / "metrics.json").read_text())
    m["training"] = {"seed": seed}
    (d / name / "metrics.json").write_text(json.dumps(m))


def test_t_interval_matches_student_t():
    """The 95 % interval is Student's t: known quantiles, and the half-width of a textbook sample."""
    from eco_torchrl.report.runs import ci95, t975

    scipy_stats = pytest.importorskip("scipy.stats")
    for df in (1, 2, 4, 9, 10, 11, 14, 29, 100):
        assert t975(df) == pytest.approx(
            float(scipy_stats.t.ppf(0.975, df)), abs=2e-3
        )  # the table's interpolation between df
    m, h = ci95([1.0, 2.0, 3.0, 4.0, 5.0])  # sd 1.5811, n 5: 2.776 * 1.5811 / sqrt(5) = 1.963
    assert m == 3.0 and h == pytest.approx(1.963, abs=1e-3)  # 3 decimals by hand
    assert ci95([2.0])[1] != ci95([2.0])[1]  # one seed: no interval (nan)


def test_report_intervals_and_paired_compare(tmp_path):
    """Each setting gets its t-interval; --compare pairs the runs by seed: A - B is 2 on every seed here
    (a constant shift with seed noise that cancels in pairs), so the paired interval is [2, 2] and
    resolved, although the unpaired intervals overlap."""
    noise = [0.0, 10.0, -7.0, 4.0, 1.0]
    for s, e in enumerate(noise):
        _seeded(tmp_path, f"a{s}", 12.0 + e, s, ["reward.w_fuel=2"])
        _seeded(tmp_path, f"b{s}", 10.0 + e, s, ["reward.w_fuel=1"])
    out = tmp_path / "summary.md"
    assert main([str(tmp_path), "--out", str(out), "--compare", "reward.w_fuel=2", "reward.w_fuel=1"]) == 0
    text = out.read_text()
    assert "95 % Student-t" in text
    row = [ln for ln in text.splitlines() if ln.startswith("| fuel saving % |")][0]
    assert "| 5 | 2.000 | [2.000, 2.000] | yes |" in row
    with open(out.with_suffix(".csv")) as f:
        rows = list(csv.DictReader(f))
    a = next(r for r in rows if r["setting"] == "reward.w_fuel=2")
    assert float(a["fuel_saving_vs_human_pct_ci95"]) > 2.0  # the unpaired interval is wider than the shift
    assert main([str(tmp_path), "--out", str(out), "--compare", "S1", "reward.w_fuel=9"]) == 2  # one error line


def test_report_against_pairs_every_setting_with_the_base(tmp_path):
    """--against B: each other setting paired by seed against B in one table; a constant shift is resolved
    (marked *), a shift that flips sign with the seed is not."""
    noise = [0.0, 10.0, -7.0, 4.0, 1.0]
    for s, e in enumerate(noise):
        _seeded(tmp_path, f"a{s}", 12.0 + e, s, ["reward.w_fuel=2"])
        _seeded(tmp_path, f"b{s}", 10.0 + e, s, ["reward.w_fuel=1"])
        _seeded(tmp_path, f"c{s}", 10.0 + e + (1.0 if s % 2 else -1.0), s, ["reward.w_fuel=3"])
    out = tmp_path / "summary.md"
    assert main([str(tmp_path), "--out", str(out), "--against", "reward.w_fuel=1"]) == 0
    text = out.read_text().split("## Paired against reward.w_fuel=1")[1]
    rows = {ln.split("|")[1].strip().split(" ", 1)[1]: ln for ln in text.splitlines() if ln.startswith("| S")}
    assert set(rows) == {"reward.w_fuel=2", "reward.w_fuel=3"}
    assert "| 5 | +2.000* [2.000, 2.000] |" in rows["reward.w_fuel=2"]
    assert "| 5 | -0.200 [" in rows["reward.w_fuel=3"]
    assert main([str(tmp_path), "--out", str(out), "--against", "reward.w_fuel=7"]) == 2


def test_evaluations_of_trained_runs_group_by_the_trained_setting_and_pair_by_its_seed(tmp_path):
    """An evaluate.py run of ``checkpoint=<a training run>`` takes that run's overrides (its setting and seed),
    so ``--against`` pairs evaluations (e.g. on the validation split, with a string behind) by seed."""
    from eco_torchrl.report.runs import collect

    train, ev = tmp_path / "train", tmp_path / "eval"
    for i, (s, w) in enumerate([(0, 0), (1, 0), (0, 2), (1, 2)]):
        _run(train, str(i), 0.0, [f"seed={s}", f"reward.w_fuel_behind={w}"])
        _run(ev, str(i), 10.0 + w + s, [f"checkpoint={train / str(i)}", "split=val", "platoon.pattern=av\\ human*5"])
    rows = collect([ev], "ecofollower")
    assert sorted(r["seed"] for r in rows) == [0, 0, 1, 1]
    assert {setting_of(r["overrides"].split()) for r in rows} == {
        "platoon.pattern=av_human*5 reward.w_fuel_behind=0 split=val",
        "platoon.pattern=av_human*5 reward.w_fuel_behind=2 split=val",
    }
    out = tmp_path / "summary.md"
    assert main([str(ev), "--out", str(out), "--against", "reward.w_fuel_behind=0"]) == 0
    line = [ln for ln in out.read_text().splitlines() if ln.startswith("| S2") or ln.startswith("| S1")]
    assert any("| 2 | +2.000" in ln for ln in line)  # two pairs, each +2 points


def test_the_string_behind_the_car_gets_its_table_by_setting_with_the_oracle_share(tmp_path):
    """Evaluations with a string behind the car (a platoon block per row; one with oracle=<dir> also the
    share of the oracle's string saving): per setting, the mean and 95 % interval of the string's
    columns, in their own table; runs without a string have none."""
    for i, (w, share) in enumerate([(0, 0.4), (0, 0.5), (2, 0.6), (2, 0.8)]):
        _run(tmp_path, str(i), 20.0, [f"seed={i % 2}", f"reward.w_fuel_behind={w}"])
        f = tmp_path / str(i) / "metrics.json"
        m = json.loads(f.read_text())
        m["models"]["ecofollower"]["platoon"] = {
            "string": {"vt_micro": {"saving_vs_baseline_pct": 10 * share, "behind_saving_vs_baseline_pct": 1.0}},
            "last_car_distance_vs_baseline_pct": 0.5,
            "speed_amplification_last": 1.01,
            "string_saving_share_of_oracle": share,
        }
        f.write_text(json.dumps(m))
    out = tmp_path / "summary.md"
    assert main([str(tmp_path), "--out", str(out)]) == 0
    text = out.read_text()
    assert "## The string behind the car, by setting" in text and "share of the oracle's string saving" in text
    rows = [ln for ln in text.split("## The string behind the car")[1].splitlines() if ln.startswith("| S")][:2]
    assert rows[0].endswith("| 0.450 ± 0.635 |") and rows[1].endswith("| 0.700 ± 1.271 |"), rows
    _run(tmp_path / "plain", "0", 20.0, ["seed=0"])
    assert main([str(tmp_path / "plain"), "--out", str(tmp_path / "p.md")]) == 0
    assert "The string behind the car" not in (tmp_path / "p.md").read_text()


def _with_config(d, name, env: dict):
    (d / name / ".hydra" / "config.yaml").write_text(json.dumps({"env": env}))  # JSON is YAML


def _with_energy(d, name, savings: dict):
    f = d / name / "metrics.json"
    m = json.loads(f.read_text())
    m["models"]["ecofollower"]["fuel_models"] = {k: {"saving_vs_human_pct": v} for k, v in savings.items()}
    f.write_text(json.dumps(m))


def test_curve_reads_each_settings_value_the_policy_uses_and_its_share_of_the_oracle(tmp_path):
    """--curve env.preview_s: x from each run's resolved config, 0 where env.obs has no lead_preview (the
    default runs, whose config still holds the field's default 5.0), points sorted by x, the share of an
    oracle row's saving, the figure written, and the saving under each energy model every run has (HBEFA4
    here; fastsim only in some runs: no column); a setting whose runs disagree on x is one error line."""
    for s, (base, pv2) in enumerate([(20.0, 24.0), (22.0, 25.0)]):
        _seeded(tmp_path, f"none{s}", base, s, [])
        _with_config(tmp_path, f"none{s}", {"obs": ["v", "gap", "rel"], "preview_s": 5.0})
        _with_energy(tmp_path, f"none{s}", {"vt_micro": base, "hbefa4": 4.0 + 2 * s, "fastsim:conv": 9.0})
        _seeded(tmp_path, f"pv{s}", pv2, s, ["env.preview_s=2"])
        _with_config(tmp_path, f"pv{s}", {"obs": ["v", "gap", "rel", "lead_preview"], "preview_s": 2.0})
        _with_energy(tmp_path, f"pv{s}", {"vt_micro": pv2, "hbefa4": 7.0})
    orc = tmp_path / "oracle"
    (orc / ".hydra").mkdir(parents=True)
    (orc / "metrics.json").write_text(json.dumps({"data": "x", "n_events": 3, "models": {"oracle": _metrics(40.0)}}))
    out = tmp_path / "summary.md"
    assert main([str(tmp_path), "--out", str(out), "--curve", "env.preview_s"]) == 0
    rows = [
        ln
        for ln in (tmp_path / "curve.md").read_text().splitlines()
        if ln.startswith("| 0 |") or ln.startswith("| 2 |")
    ]
    assert [r.split(" | ")[1] for r in rows] == ["(defaults)", "env.preview_s=2"]  # x = 0 first
    assert "21.00 +- " in rows[0] and "| 0.525 +- " in rows[0]  # mean of 20, 22; 21 / 40
    assert "24.50 +- " in rows[1] and "| 0.613 +- " in rows[1]
    assert "hbefa4 saving vs human % |" in (tmp_path / "curve.md").read_text()
    assert (
        "fastsim" not in (tmp_path / "curve.md").read_text()
        and "vt_micro saving" not in (tmp_path / "curve.md").read_text()
    )
    assert rows[0].endswith("| 5.00 +- 12.71 |") and rows[1].endswith("| 7.00 +- 0.00 |")  # mean of 4, 6; t(1) = 12.71
    assert (tmp_path / "curve.png").stat().st_size > 0
    _with_config(tmp_path, "pv1", {"obs": ["v", "gap", "rel", "lead_preview"], "preview_s": 5.0})
    assert main([str(tmp_path), "--out", str(out), "--curve", "env.preview_s"]) == 2
    assert main([str(tmp_path), "--out", str(out), "--curve", "env.nope"]) == 2


def _point(d, name, rows: dict, overrides=(), n_events=3, oracle_block=None):
    """A run dir whose metrics.json has ``rows`` {model: (distance %, saving %)}."""
    r = d / name
    (r / ".hydra").mkdir(parents=True)
    (r / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    models = {
        k: {"distance_gap_vs_human_pct": dist, "fuel_saving_vs_human_pct": s, "collisions": 0}
        for k, (dist, s) in rows.items()
    }
    m = {"data": "synthetic", "n_events": n_events, "models": models}
    if oracle_block is not None:
        m["oracle"] = {"end_target": oracle_block}
    (r / "metrics.json").write_text(json.dumps(m))


def test_report_distance_gives_each_row_its_share_of_the_ceiling_at_its_own_distance(tmp_path, capsys):
    """The oracle's points make the ceiling against distance (linear between them); a row's share is of the
    ceiling at its distance, none outside the oracle's range, and points of other events never mix."""
    end = {"row": "human", "offset_pct": 0.0, "margin_m": 0.0}
    _point(tmp_path, "o0", {"human": (0.0, 0.0), "oracle": (0.0, 30.0)}, ["oracle.end_offset_pct=0"], oracle_block=end)
    _point(
        tmp_path, "o2", {"oracle": (2.0, 20.0)}, ["oracle.end_offset_pct=2"], oracle_block={**end, "offset_pct": 2.0}
    )
    _point(tmp_path, "rl0", {"ecofollower": (1.0, 20.0), "idm": (5.0, 10.0), "oracle": (0.0, 30.0)}, ["seed=0"])
    _point(tmp_path, "rl1", {"ecofollower": (1.0, 22.0)}, ["seed=1"])
    _point(tmp_path, "w", {"ecofollower": (0.5, 21.0)}, ["reward.w_headway=0.6", "seed=0"])
    _point(tmp_path, "other", {"ecofollower": (1.0, 5.0)}, ["seed=0"], n_events=7)
    # an oracle solved to the w_headway=0.6 run's own end positions: that row's exact ceiling
    own = {**end, "run": str(tmp_path / "w" / "trajectories.npz"), "row": "ecofollower"}
    _point(tmp_path, "ow", {"oracle": (0.5, 28.0)}, ["oracle.end_target=x"], oracle_block=own)
    assert main(["distance", str(tmp_path), "--out", str(tmp_path / "rep")]) == 0
    with open(tmp_path / "rep" / "distance.csv") as fh:
        rows = list(csv.DictReader(fh))
    by = {(r["row"], r["setting"], r["run"].endswith("other")): r for r in rows}
    rl = by[("ecofollower", "(defaults)", False)]
    assert int(rl["n"]) == 2 and float(rl["saving_pct"]) == pytest.approx(21.0)  # the seeds averaged
    assert float(rl["ceiling_pct"]) == pytest.approx(25.0) and float(rl["share"]) == pytest.approx(21.0 / 25.0)
    w = by[("ecofollower", "reward.w_headway=0.6", False)]
    assert w["ceiling_kind"] == "exact" and float(w["share"]) == pytest.approx(21.0 / 28.0)  # not the curve's 27.5
    assert rl["ceiling_kind"] == "curve"
    assert by[("idm", "(defaults)", False)]["share"] in ("", "nan")  # beyond the ceiling's points: no share
    assert by[("ecofollower", "(defaults)", True)]["share"] in ("", "nan")  # other events: no oracle there
    assert {r["setting"] for r in rows if r["row"] == "oracle"} == {
        "the humans' end",
        "the humans' end +2 %",
        "ecofollower's own end (reward.w_headway=0.6)",
    }
    assert not [r for r in rows if r["row"] == "human"]
    assert (tmp_path / "rep" / "distance.png").stat().st_size > 0
    assert "share of it" in capsys.readouterr().out


def _trained(d, name, families: dict):
    """A training run dir whose best.pt's validation row has the stress ``families``."""
    r = d / name
    r.mkdir(parents=True)
    t = {"best_episode": 7, "validation": [{"episode": 3}, {"episode": 7, "stress_by_family": families}]}
    (r / "metrics.json").write_text(json.dumps({"models": {}, "training": t}))
    return r


def _val_eval(d, name, trained, seed, own: dict, idm: dict, string=(10.0, 8.0), split="val", lag=0.5):
    """A validation evaluation of ``trained``: savings per model of the policy (``own``) and IDM."""
    r = d / name
    (r / ".hydra").mkdir(parents=True)
    (r / ".hydra" / "overrides.yaml").write_text(f"- checkpoint={trained}\n- split={split}\n")
    (r / ".hydra" / "config.yaml").write_text(f"split: {split}\n")
    (trained / ".hydra").mkdir(exist_ok=True)
    (trained / ".hydra" / "overrides.yaml").write_text(
        f"- seed={seed}\n" + ("- reward.w_headway=0.6\n" if "w" in name else "")
    )

    def row(sav, s):
        return {
            "fuel_models": {k: {"saving_vs_human_pct": v} for k, v in sav.items()},
            "platoon": {"string": {"vt_micro": {"saving_vs_baseline_pct": s}}},
            "distance_gap_vs_human_pct": lag,
            "collisions": 0,
            "stalled_events": 0,
        }

    m = {"checkpoint": str(trained), "models": {"ecofollower": row(own, string[0]), "idm": row(idm, string[1])}}
    (r / "metrics.json").write_text(json.dumps(m))


def test_report_select_judges_each_run_by_its_weakest_energy_margin_the_string_and_the_stress_families(
    tmp_path, capsys
):
    from eco_torchrl.report.select import MODELS, judge

    idm = dict.fromkeys(MODELS, 10.0)
    ok = {"a": {"fuel_per_km_vs_idm": 0.9, "emergency_brake_frac": 0.0005, "emergency_brake_idm": 0.0}}
    bad = {
        "a": {"fuel_per_km_vs_idm": 1.1, "emergency_brake_frac": 0.0005, "emergency_brake_idm": 0.0},
        "b": {"fuel_per_km_vs_idm": 0.9, "emergency_brake_frac": 0.01, "emergency_brake_idm": 0.002},
        "c": {"fuel_per_km_vs_idm": 1.2, "emergency_brake_frac": 0.01, "emergency_brake_idm": 0.0},  # fails twice
    }
    for s in (0, 1):
        _val_eval(
            tmp_path, f"d{s}", _trained(tmp_path, f"t{s}", ok), s, {**idm, "vt_micro": 15.0 + s, "hbefa4": 12.0}, idm
        )
        _val_eval(tmp_path, f"w{s}", _trained(tmp_path, f"tw{s}", bad), s, dict.fromkeys(MODELS, 16.0), idm)
    assert main(["select", str(tmp_path), "--against", "(defaults)"]) == 0
    runs = {r["run"].rsplit("/", 1)[-1]: r for r in json.loads((tmp_path / "select.json").read_text())["runs"]}
    d0 = runs["d0"]
    assert d0["energy"] == pytest.approx(0.0)  # the weakest model (the Ford Fusion at IDM's saving), not the mean
    assert d0["string"] == pytest.approx(2.0) and d0["score"] == pytest.approx(1.0) and d0["families_failed"] == 0
    w0 = runs["w0"]
    assert w0["families_failed"] == 3 and len(w0["failures"]) == 4  # a family failing twice counts once
    assert w0["score"] == pytest.approx(0.5 * (6.0 + 2.0) - 30.0)
    out = capsys.readouterr().out
    assert "reward.w_headway=0.6" in out and "**(base)**" in out and "-27.00 [" in out  # paired by seed
    # what the rule cannot judge is one line naming the fix
    _val_eval(tmp_path / "t", "x", _trained(tmp_path / "t", "tx", ok), 0, idm, idm, split="test")
    assert main(["select", str(tmp_path / "t")]) == 2
    assert "validation evaluations (split=val)" in capsys.readouterr().err
    m = json.loads((tmp_path / "d0" / "metrics.json").read_text())
    del m["models"]["ecofollower"]["fuel_models"]["hbefa4"]
    with pytest.raises(ValueError, match="no fuel model hbefa4"):
        judge(m, {}, tmp_path / "d0")


def test_a_trained_runs_setting_is_read_against_todays_defaults(tmp_path):
    """A run made under an older default (reward.w_headway=1.0 before 0.9.0) is labelled by the value it ran
    with, never '(defaults)'; an override stays as given (even one that set what is now the default); a group
    whose option was chosen (agent=td3: its YAML's values) is not compared; an evaluation of a trained run
    takes the trained run's setting. Runs without a resolved config keep their overrides as they are."""
    from eco_torchrl.physics.reward import RewardParams
    from eco_torchrl.report.runs import _overrides, setting_of

    now = RewardParams().w_headway

    def trained(name, overrides, reward, agent=None):
        r = tmp_path / name
        (r / ".hydra").mkdir(parents=True)
        (r / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
        cfg = {"reward": reward, "agent": agent or {"algo": "ddpg", "lr_actor": 1e-4}, "seed": 0}
        (r / ".hydra" / "config.yaml").write_text(json.dumps(cfg))
        (r / "best.pt").write_bytes(b"")
        return r

    old = trained("old", ["seed=0"], {"w_headway": now + 0.4, "w_fuel": 1.0, "gone_key": 3})
    became = trained("became", ["seed=1", f"reward.w_headway={now}"], {"w_headway": now, "w_fuel": 1.0})
    other = trained("other", ["seed=0", "reward.w_fuel=2"], {"w_headway": now, "w_fuel": 2.0})
    td3 = trained("td3", ["seed=0", "agent=td3"], {"w_headway": now}, {"algo": "td3", "policy_delay": 5})
    setting = lambda r: setting_of(_overrides(r).split())  # noqa: E731
    assert setting(old) == f"reward.w_headway={now + 0.4}"
    assert (
        setting(became) == f"reward.w_headway={now}"
        and setting(other) == "reward.w_fuel=2"
        and setting(td3) == "agent=td3"
    )
    ev = tmp_path / "eval_old"
    (ev / ".hydra").mkdir(parents=True)
    (ev / ".hydra" / "overrides.yaml").write_text(f"- checkpoint={old}\n- data=ngsim\n")
    assert setting(ev) == f"data=ngsim reward.w_headway={now + 0.4}"
    bare = tmp_path / "bare"
    (bare / ".hydra").mkdir(parents=True)
    (bare / ".hydra" / "overrides.yaml").write_text(f"- reward.w_headway={now}\n")
    assert setting(bare) == f"reward.w_headway={now}"  # (no config, no best.pt: as given)
