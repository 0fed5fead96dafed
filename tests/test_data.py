import numpy as np
import pandas as pd
import pytest
import scipy.io
import torch
from conftest import needs_data

from eco_torchrl.apps.config import compose, load
from eco_torchrl.apps.data import stats
from eco_torchrl.data import DataError, build_splits, from_arrays, generate_synthetic, load_ngsim_dir
from eco_torchrl.data.extract import extract_csv
from eco_torchrl.data.loaders import POOL_FILES, load_mat, load_npy
from eco_torchrl.env.rollout import human_trajectories, metrics_of


def _ngsim_cfg(data_dir, *extra):
    return compose("evaluate", ["data=ngsim", f"data.dir={data_dir}", *extra])


# ---------------------------------------------------------------- real files
def test_real_counts(ngsim_pools, data_dir):
    assert len(ngsim_pools["test"]) == 403
    assert len(ngsim_pools["train"]) == 290
    assert ngsim_pools["test"].n_steps == 98276
    sp = build_splits(_ngsim_cfg(data_dir).data)
    assert len(sp.test) == 403 and len(sp.train) + len(sp.val) == 290
    assert not set(sp.train.names) & set(sp.val.names)
    rnd = build_splits(_ngsim_cfg(data_dir, "data.split=random").data)
    assert len(rnd.train) + len(rnd.val) + len(rnd.test) == 693
    assert len(rnd.test) == round(0.3 * 693)


def test_duplicates_removed(data_dir):
    a, _ = load_npy(data_dir / POOL_FILES[0])
    b, _ = load_npy(data_dir / POOL_FILES[1])
    m, _ = load_mat(data_dir / "zhu2020_testSet.mat")
    assert len(a) + len(b) == 403 and len(m) == 403  # 806 events in the files, 693 unique


def test_paper_statistics(ngsim_pools):
    s = stats(ngsim_pools["test"])
    assert round(s["lead_speed_median"], 2) == 8.14
    assert round(s["follower_speed_median"], 2) == 8.07
    assert round(s["gap_median"], 2) == 12.12
    assert round(s["gap_max"], 2) == 61.06


def test_human_row_reproduces_paper_ground_truth(ngsim_pools):
    cfg = compose("evaluate")
    m = metrics_of(human_trajectories(ngsim_pools["test"]), cfg.env)
    assert round(m["headway_median"], 3) == 1.476
    assert round(m["ttc_median"], 3) == 4.625
    assert m["ttc_signed_median"] < 0
    assert m["collisions"] == 0


def test_data_convention_in_real_files(ngsim_pools):
    td = ngsim_pools["test"].td
    e = 0
    L = int(td["length"][e])
    g, r = td["gap"][e, :L], td["rel"][e, :L]
    assert torch.allclose(
        g[1:], g[:-1] + 0.1 * r[1:], atol=2e-4
    )  # the files store float32 gaps of up to ~100 m: 100 x 2^-24 x 2 roundings


# ---------------------------------------------------------------- bad input
def test_missing_dir_message(tmp_path):
    with pytest.raises(DataError, match="ECO_TORCHRL_DATA") as e:
        load_ngsim_dir(tmp_path / "nope")
    assert "data=synthetic" in str(e.value) and "nope" in str(e.value)


def _good_dir(tmp_path, test_events, pool_events):
    scipy.io.savemat(
        tmp_path / "zhu2020_testSet.mat",
        {"validationData": np.array([[e] for e in test_events] + [[None]], dtype=object)[:-1]},
    )
    for f, evs in zip(POOL_FILES, pool_events):
        arr = np.empty(len(evs), dtype=object)
        arr[:] = evs
        np.save(tmp_path / f, arr, allow_pickle=True)
    return tmp_path


def _ev(T=50, v=8.0, gap=12.0):
    t = np.arange(T)
    return np.stack([np.full(T, gap), np.full(T, v) + 0.01 * t, np.zeros(T), np.full(T, v) + 0.01 * t], 1)


def test_small_dir_loads_and_dedups(tmp_path):
    a, b, c = _ev(50, 8), _ev(60, 9), _ev(70, 10)
    d = _good_dir(tmp_path, [a, b], [[a, c], [c]])
    pools = load_ngsim_dir(d)
    assert len(pools["test"]) == 2 and len(pools["train"]) == 1
    assert pools["train"].names == ["transfollower_test_NGSIM.npy[1]"]


def test_corrupt_files(tmp_path):
    d = _good_dir(tmp_path, [_ev()], [[_ev(60)], [_ev(70)]])
    (d / POOL_FILES[1]).write_bytes(b"this is not numpy")
    with pytest.raises(DataError, match="transfollower_val_NGSIM.npy: unreadable"):
        load_ngsim_dir(d)
    (d / "zhu2020_testSet.mat").write_bytes(b"garbage" * 20)
    with pytest.raises(DataError, match="zhu2020_testSet.mat: unreadable"):
        load_ngsim_dir(d)


def test_missing_key(tmp_path):
    scipy.io.savemat(tmp_path / "x.mat", {"other": np.zeros(3)})
    with pytest.raises(DataError, match="key 'validationData' not found"):
        load_mat(tmp_path / "x.mat")


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda e: e[:, :3], r"expected a \(T, 4\) array"),
        (lambda e: e.reshape(-1), r"expected a \(T, 4\) array"),
        (lambda e: np.where(np.arange(e.size).reshape(e.shape) == 41, np.nan, e), "NaN or inf at step 10, column v"),
        (lambda e: np.where(np.arange(e.size).reshape(e.shape) == 3, np.inf, e), "NaN or inf at step 0, column v_lead"),
        (lambda e: e * np.array([1, -1, 1, 1]), "negative v"),
        (lambda e: e[:5], "shorter than the configured minimum 20"),
    ],
)
def test_bad_events_name_the_event(tmp_path, mutate, match):
    good = _ev()
    bad = mutate(_ev())
    d = _good_dir(tmp_path, [good], [[_ev(60), bad], [_ev(70)]])
    with pytest.raises(DataError, match=match) as e:
        load_ngsim_dir(d, min_length=20)
    assert "transfollower_test_NGSIM.npy[1]" in str(e.value)


def test_empty_split():
    cfg = compose("evaluate", ["data.n_events=1"])
    with pytest.raises(DataError, match="empty"):
        build_splits(cfg.data)
    with pytest.raises(ValueError, match="needs the real data"):  # the config's rule (DataConfig.rules)
        load(compose("evaluate", ["data.split=paper"]))


def test_config_rejects_unknown_keys_and_types():
    with pytest.raises(Exception, match="nonexistent"):
        compose("evaluate", ["data.nonexistent=1"])
    with pytest.raises(Exception, match="w_fuel"):
        compose("evaluate", ["reward.w_fuel=abc"])


# ---------------------------------------------------------------- synthetic
def test_synthetic_deterministic_and_plausible():
    a, b, c = generate_synthetic(40, seed=1), generate_synthetic(40, seed=1), generate_synthetic(40, seed=2)
    assert all(torch.equal(a.td[k], b.td[k]) for k in ("gap", "v", "rel", "v_lead", "length"))
    assert not torch.equal(a.td["v_lead"], c.td["v_lead"])
    s = stats(generate_synthetic(200, seed=0))
    assert 6 < s["lead_speed_median"] < 11 and 6 < s["follower_speed_median"] < 11
    assert 8 < s["gap_median"] < 20
    td = a.td
    mask = torch.arange(td["gap"].shape[1])[None] < td["length"][:, None]
    assert (td["gap"][mask] > 0).all()
    assert (a.length >= 150).all()
    L = int(td["length"][0])
    assert torch.allclose(
        td["gap"][0, 1:L], td["gap"][0, : L - 1] + 0.1 * td["rel"][0, 1:L], atol=1e-9
    )  # float64 integration of the same rule
    assert a.source.startswith("synthetic")


# ---------------------------------------------------------------- NGSIM CSV extractor
def _csv(tmp_path):
    ft = 1 / 0.3048
    rows = []
    # leader 1, follower 2 in lane 3 for 20 s; then follower 2 gets leader 4 for 10 s (too short)
    for k in range(300):
        f = 100 + k
        y1 = (50 + 10 * k * 0.1) * ft
        rows.append(
            dict(Vehicle_ID=1, Frame_ID=f, Local_Y=y1, v_Length=4.5 * ft, v_Vel=10 * ft, Lane_ID=3, Preceding=0)
        )
        pre = 1 if k < 200 else 4
        rows.append(
            dict(
                Vehicle_ID=2,
                Frame_ID=f,
                Local_Y=(30 + 10 * k * 0.1) * ft,
                v_Length=4.0 * ft,
                v_Vel=10 * ft,
                Lane_ID=3,
                Preceding=pre,
            )
        )
        rows.append(
            dict(
                Vehicle_ID=4,
                Frame_ID=f,
                Local_Y=(45 + 10 * k * 0.1) * ft,
                v_Length=4.0 * ft,
                v_Vel=10 * ft,
                Lane_ID=3,
                Preceding=1,
            )
        )
        # vehicle 5 follows 1 too slowly (filtered: |rel| > 2.5)
        rows.append(
            dict(
                Vehicle_ID=5,
                Frame_ID=f,
                Local_Y=(10 + 5 * k * 0.1) * ft,
                v_Length=4.0 * ft,
                v_Vel=5 * ft,
                Lane_ID=3,
                Preceding=1,
            )
        )
    p = tmp_path / "ngsim.csv"
    pd.DataFrame(rows).to_csv(p, index=False)
    return p


def test_extractor(tmp_path):
    es = extract_csv(_csv(tmp_path))
    assert len(es) == 2  # (2 follows 1 for 20 s) and (4 follows 1 for 30 s)
    names = sorted(es.names)
    assert names == ["veh2_lead1_frame100", "veh4_lead1_frame100"]
    i = es.names.index("veh2_lead1_frame100")
    assert int(es.length[i]) == 200
    assert es.td["gap"][i, 0].item() == pytest.approx(50 - 4.5 - 30, abs=1e-9)  # float64 of CSV values
    assert es.td["v"][i, 0].item() == pytest.approx(10.0)
    assert es.td["rel"][i].abs().max().item() < 1e-9
    short = extract_csv(_csv(tmp_path), min_duration=25.0)
    assert len(short) == 1


def test_extractor_errors(tmp_path):
    p = tmp_path / "bad.csv"
    pd.DataFrame({"Vehicle_ID": [1]}).to_csv(p, index=False)
    with pytest.raises(DataError, match="missing NGSIM columns"):
        extract_csv(p)


def test_from_arrays_pads_with_last_row():
    es = from_arrays([_ev(30), _ev(40)], ["a", "b"], "unit")
    assert es.td["v"].shape == (2, 40)
    assert es.td["v"][0, 35] == es.td["v"][0, 29]
    assert [a.shape for a in es.arrays()] == [(30, 4), (40, 4)]


def test_extracted_events_train_as_data_files(tmp_path):
    from eco_torchrl.apps.data import main as data_main
    from eco_torchrl.data.loaders import load_files

    out = tmp_path / "events.npz"
    assert data_main(["extract", str(_csv(tmp_path)), str(out)]) == 0
    es = load_files([out, out], min_length=20)  # the second copy is deduplicated away
    assert len(es) == 2 and es.source.startswith("files:")
    more = tmp_path / "more.npy"
    arr = np.empty(10, dtype=object)
    arr[:] = generate_synthetic(10, seed=9).arrays()
    np.save(more, arr, allow_pickle=True)
    sp = build_splits(compose("evaluate", ["data=files", f"data.files=[{out},{more}]"]).data)
    assert len(sp.train) + len(sp.val) + len(sp.test) == 12
    with pytest.raises(DataError, match="needs data.files"):
        build_splits(compose("evaluate", ["data=files"]).data)
    with pytest.raises(DataError, match="unsupported file type"):
        build_splits(compose("evaluate", ["data=files", f"data.files=[{tmp_path / 'x.txt'}]"]).data)


# ---------------------------------------------------------------- the pickle-free .npz event format
def test_npz_round_trip_extract_to_data_files(tmp_path, capsys, monkeypatch):
    from eco_torchrl.apps.data import main as data_main
    from eco_torchrl.data import load_all, load_npz

    csv = _csv(tmp_path)
    ref = extract_csv(csv)
    out = tmp_path / "events.npz"
    assert data_main(["extract", str(csv), str(out)]) == 0
    with np.load(out, allow_pickle=False) as z:  # exactly the spec
        assert sorted(z.files) == ["names", "offsets", "values"]
        assert z["values"].dtype == np.float64 and z["values"].shape == (ref.n_steps, 4)
        assert z["offsets"].dtype == np.int64 and z["offsets"].tolist() == [0, *np.cumsum(ref.length.tolist())]
        assert z["names"].dtype.kind == "U" and list(z["names"]) == ref.names
    arrays, names = load_npz(out)
    assert all(np.array_equal(a, b) for a, b in zip(arrays, ref.arrays()))
    assert names == [f"events.npz[{i}:{n}]" for i, n in enumerate(ref.names)]
    es = load_all(compose("evaluate", ["data=files", f"data.files=[{out}]", "split=all"]).data).get("all")
    assert len(es) == 2 and torch.equal(es.td["v"], ref.td["v"])
    assert "pickle" not in capsys.readouterr().err  # no note for the pickle-free format
    # a .npy output is refused; without an output name, <csv stem>.npz in the current directory
    assert data_main(["extract", str(csv), str(tmp_path / "out.npy")]) == 2
    assert "pickle-free .npz" in capsys.readouterr().err
    monkeypatch.chdir(tmp_path / "..")
    assert data_main(["extract", str(csv)]) == 0
    assert len(load_npz(tmp_path / ".." / "ngsim.npz")[0]) == 2


def test_save_events_without_names_and_convert(tmp_path, capsys):
    from eco_torchrl.apps.data import main as data_main
    from eco_torchrl.data import load_npz, save_events

    ev = generate_synthetic(3, seed=4).arrays()
    p = save_events(tmp_path / "a.npz", ev)
    with np.load(p, allow_pickle=False) as z:
        assert "names" not in z.files
    arrays, names = load_npz(p)
    assert names == ["a.npz[0]", "a.npz[1]", "a.npz[2]"] and all(np.array_equal(x, y) for x, y in zip(arrays, ev))
    with pytest.raises(DataError, match="name the file"):
        save_events(tmp_path / "a.npy", ev)
    obj = np.empty(3, dtype=object)
    obj[:] = ev
    np.save(tmp_path / "old.npy", obj, allow_pickle=True)
    assert data_main(["convert", str(tmp_path / "old.npy"), str(tmp_path / "new.npz")]) == 0
    assert all(np.array_equal(x, y) for x, y in zip(load_npz(tmp_path / "new.npz")[0], ev))


def test_loading_npy_object_array_prints_the_pickle_note(tmp_path, capsys):
    ev = generate_synthetic(2, seed=4).arrays()
    obj = np.empty(2, dtype=object)
    obj[:] = ev
    np.save(tmp_path / "obj.npy", obj, allow_pickle=True)
    arrays, _ = load_npy(tmp_path / "obj.npy")
    err = capsys.readouterr().err
    assert "obj.npy" in err and "pickle" in err and len(arrays) == 2
    np.save(tmp_path / "plain.npy", ev[0])  # one event as a plain float array: no pickle, no note
    arrays, _ = load_npy(tmp_path / "plain.npy")
    assert len(arrays) == 1 and "pickle" not in capsys.readouterr().err


def _npz(path, **arrays):
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    "content,match",
    [
        (dict(offsets=np.array([0, 30])), r"missing key\(s\) \['values'\]"),
        (dict(values=np.zeros((30, 4))), r"missing key\(s\) \['offsets'\]"),
        (dict(values=np.zeros((30, 3)), offsets=np.array([0, 30])), "values must be a numeric"),
        (dict(values=np.zeros((30, 4)), offsets=np.array([0.0, 30.0])), "offsets must be an integer"),
        (dict(values=np.zeros((30, 4)), offsets=np.array([[0, 30]])), "offsets must be an integer"),
        (dict(values=np.zeros((30, 4)), offsets=np.array([0])), "offsets must be an integer"),
        (dict(values=np.zeros((30, 4)), offsets=np.array([0, 20])), "bad offsets"),
        (dict(values=np.zeros((30, 4)), offsets=np.array([1, 30])), "bad offsets"),
        (dict(values=np.zeros((30, 4)), offsets=np.array([0, 20, 10, 30])), "bad offsets"),
        (dict(values=np.zeros((30, 4)), offsets=np.array([0, 30]), names=np.array(["a", "b"])), "names must be"),
        (dict(values=np.zeros((30, 4)), offsets=np.array([0, 30]), names=np.array([1])), "names must be"),
    ],
)
def test_malformed_npz_is_a_clear_error(tmp_path, content, match):
    from eco_torchrl.data import load_files

    p = _npz(tmp_path / "bad.npz", **content)
    with pytest.raises(DataError, match=match) as e:
        load_files([p])
    assert str(p) in str(e.value)


def test_npz_never_unpickles(tmp_path):
    from eco_torchrl.data import load_npz

    obj = np.empty(1, dtype=object)
    obj[0] = np.zeros((30, 4))
    p = _npz(tmp_path / "pickled.npz", values=obj, offsets=np.array([0, 30]))
    with pytest.raises(DataError, match="pickled.npz: unreadable .npz event file.*allow_pickle"):
        load_npz(p)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DataError, match="junk.npz: unreadable"):
        load_npz(tmp_path / "junk.npz")


# ---------------------------------------------------------------- split=all
def test_split_all_takes_every_event(tmp_path):
    from eco_torchrl.data import load_all, save_events

    one = save_events(tmp_path / "one.npz", generate_synthetic(1, seed=2).arrays())
    cfg = compose("evaluate", ["data=files", f"data.files=[{one}]", "split=all"])
    with pytest.raises(DataError):
        build_splits(cfg.data)  # one event cannot be split...
    a = load_all(cfg.data)  # ...but it can be evaluated
    assert len(a.get("all")) == 1 and a.split == "all" and a.data.startswith("files:")
    syn = compose("evaluate", ["data.n_events=30"]).data
    sp = build_splits(syn)
    everything = load_all(syn).get("all")
    assert len(everything) == 30 == len(sp.get("all"))
    assert sorted(everything.names) == sorted(sp.get("all").names)


@needs_data
def test_split_all_ngsim(data_dir):
    from eco_torchrl.data import load_all

    for split in ("paper", "random"):
        assert len(load_all(_ngsim_cfg(data_dir, f"data.split={split}").data).get("all")) == 693


# ---------------------------------------------------------------- synthetic vs real
def test_synthetic_mimics_the_extraction_filters():
    from eco_torchrl.data.synthetic import REL_MAX, V_MIN

    es = generate_synthetic(30, seed=4)
    m = es.valid_mask()
    td = es.td
    assert (td["v"][m] >= V_MIN).all() and (td["rel"][m].abs() <= REL_MAX).all() and (td["gap"][m] > 0).all()
    assert (es.length > 150).all() and (es.length <= 501).all()
    assert torch.equal(td["rel"], td["v_lead"] - td["v"])
    assert not es.has_lead_jumps


def test_synthetic_parameters_change_the_drivers():
    from dataclasses import replace

    from eco_torchrl.data.synthetic import SynthParams, distributions

    base = SynthParams()
    near = distributions(generate_synthetic(30, seed=4, params=replace(base, headway=1.0)).arrays())
    far = distributions(generate_synthetic(30, seed=4, params=replace(base, headway=2.0)).arrays())
    assert np.median(far["headway"]) > np.median(near["headway"]) + 0.4
    calm = distributions(
        generate_synthetic(30, seed=4, params=replace(base, follower_acc_sd=0.0, lead_acc_sd=0.05)).arrays()
    )
    assert np.std(calm["jerk"]) < 0.5 * np.std(near["jerk"])


def test_distances_by_hand():
    from eco_torchrl.data.synthetic import QUANTITIES, distances, distributions

    x = [np.stack([np.linspace(10, 20, 50), np.linspace(8, 9, 50), np.zeros(50), np.linspace(8, 9, 50)], -1)]
    a = distributions(x)
    assert a["accel"] == pytest.approx(np.full(49, (1 / 49) / 0.1))  # 1 m/s over 49 steps
    b = {k: v + 1.0 for k, v in a.items()}
    d = distances(a, b)
    assert set(d) == set(QUANTITIES)
    assert all(d[k]["w1"] == pytest.approx(1.0) for k in QUANTITIES)
    assert all(distances(a, a)[k]["ks"] == 0 for k in QUANTITIES)


@needs_data
def test_compare_prints_distances_beside_the_real_reference(capsys):
    from eco_torchrl.apps.data import compare, main

    assert main(["compare", "data.n_events=40"]) == 0
    out = capsys.readouterr().out
    for q in ("speed", "gap", "headway", "accel", "jerk"):
        assert f"\n{q} " in out
    assert "real test vs real train" in out and "261 events" in out
    # the fitted generator defaults: summed KS 0.48 on 100 events (the hand-set HAND_START: 1.15 on 600)
    d = compare(["data.n_events=100"])["data"]
    assert sum(v["ks"] for v in d.values()) < 0.6 and d["gap"]["ks"] < 0.1 and d["headway"]["ks"] < 0.1


def test_compare_without_the_real_data_says_so(tmp_path, monkeypatch, capsys):
    from eco_torchrl.apps.data import main

    monkeypatch.setenv("ECO_TORCHRL_DATA", str(tmp_path / "none"))
    assert main(["compare", "data.n_events=20"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(
        "error: data.dir: this command compares with the real NGSIM training events, which are missing"
    )


@needs_data
def test_fit_synthetic_moves_a_bad_start_towards_the_real_events(ngsim_pools):
    pytest.importorskip("cmaes", reason="fit-synthetic needs the cmaes package (pip install '.[calibrate]')")
    from dataclasses import replace

    from eco_torchrl.data.synthetic import FIT_BOUNDS, SynthParams, fit

    real = ngsim_pools["train"].arrays()[:60]
    fitted, hist = fit(
        real, generations=2, population=6, runs=15, start=replace(SynthParams(), lead_speed=13.0), log=lambda *_: None
    )
    assert len(hist) == 2 and hist[-1]["best"] < 2.0
    assert all(FIT_BOUNDS[k][0] <= v <= FIT_BOUNDS[k][1] for k, v in vars(fitted).items())
    assert fitted.lead_speed < 13.0
