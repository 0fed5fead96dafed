import json

from eco_torchrl.report import main


def _run(d, name, saving, overrides=()):
    r = d / name
    (r / ".hydra").mkdir(parents=True)
    (r / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    m = {k: 1.0 for k in ("fuel_per_km_saving_vs_human_pct", "distance_gap_vs_human_pct", "fuel_mean", "fuel_median",
                           "headway_median", "jerk_median", "ttc_median")}
    m.update(fuel_saving_vs_human_pct=saving, collisions=0)
    (r / "metrics.json").write_text(json.dumps({"data": "synthetic", "n_events": 3, "models": {"ecofollower": m}}))


def test_report_aggregates(tmp_path, capsys):
    _run(tmp_path, "0", 10.0, ["seed=0"])
    _run(tmp_path, "1", 20.0, ["seed=1"])
    out = tmp_path / "summary.md"
    assert main([str(tmp_path), "--out", str(out)]) == 0
    text = out.read_text()
    assert "2 runs" in text and "seed=1" in text
    mean_row = [ln for ln in text.splitlines() if ln.startswith("| **mean**")][0]
    assert "15.000" in mean_row
