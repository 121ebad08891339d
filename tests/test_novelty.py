"""EPSNoDe: features, the detector on the simulated paper cases, model files, maps and KL, search."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from data.calibration import MIN_BIAS
from data.recording import Table
from data.sim import simulate_campaign, simulate_trajectory
from novelty.detector import POWER_DEFICIT_RANGE, EPSNoDe, ModelError, nlos_corruption
from novelty.evaluation import bias_detection, detection, link_split_detection, map_divergence
from novelty.features import CIR_LENGTH, CIR_PRE, FeatureError, Features, ma_peaks
from novelty.kde import kl_divergence, map_kl, map_pdf
from novelty.maps import grid_maps
from novelty.vectors import build_vectors
from tests.helpers import run_cli


@pytest.fixture(scope="module")
def nominal():
    return [simulate_campaign("nominal", seed) for seed in range(5)]


@pytest.fixture(scope="module")
def cases():
    return {c: simulate_campaign(c, 1000) for c in ("case-b", "case-c")}


@pytest.fixture(scope="module")
def rng_model(nominal):
    return EPSNoDe("rng", seed=0).fit(nominal)  # the paper's best: 15/30, batch 32, lr 1e-3; denoising


@pytest.fixture(scope="module")
def plain_rng_model(nominal):
    return EPSNoDe("rng", seed=0, corruption=0.0).fit(nominal)  # the paper's plain autoencoder


@pytest.mark.parametrize("case", ["case-b", "case-c"])
def test_rng_flags_biased_ranges_and_finds_the_worst_points(rng_model, plain_rng_model, cases, case) -> None:
    rec = cases[case]
    scores = rng_model.score_recording(rec)
    d = bias_detection(rec, scores)
    # Measured (the README's table): the paper's plain autoencoder 0.89 / 0.81 in cases B / C, the
    # denoising one 0.93 / 0.93: trained to restore a lengthened range from the others, it keeps the
    # error on the biased anchor instead of spreading it over all of them.
    plain = bias_detection(rec, plain_rng_model.score_recording(rec))
    assert d["auroc"] >= 0.9 and plain["auroc"] >= 0.78, (d, plain)
    assert d["auroc"] > plain["auroc"]
    assert d["positives"] > 100
    maps = grid_maps(rec, scores)
    top5 = np.argsort(-maps.e_total)[:5]
    worst10 = np.argsort(-maps.truth)[:10]
    assert np.isin(top5, worst10).all(), (top5, worst10)


def test_nominal_scores_stay_low(rng_model) -> None:
    rec = simulate_campaign("nominal", 77)
    s = rng_model.score_recording(rec)
    # Another nominal day scores like the held-out nominal vectors the policy was calibrated on
    # (so R stays sigma^2 for ~95 % of its ranges), and stays at centimetres.
    q95 = np.nanpercentile(s.score, 95)
    assert q95 < 1.2 * rng_model.error_scales_[0].offset and q95 < 0.15, (q95, rng_model.error_scales_)
    assert np.all(np.isfinite(s.score))


def test_scores_follow_the_paper_definition(rng_model, cases) -> None:
    rec = cases["case-b"]
    s = rng_model.score_recording(rec)
    vec = s.vectors
    x = rec.ranges.range[vec.rows]
    z = (x - rng_model.mean_) / rng_model.scale_
    with torch.no_grad():
        y_hat = rng_model.model_(torch.as_tensor(z, dtype=torch.float32)).numpy()
    e = np.abs(y_hat - z) * rng_model.scale_  # e_i = |y_hat_i - y_i| in metres
    # float32 either way, summed in another order: agreement to 10 micrometres on centimetre scores
    np.testing.assert_allclose(s.anchor, e, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(s.total, np.sqrt(np.sum(e**2, axis=1)), rtol=1e-4, atol=1e-5)
    # every range row carries the e_i of its own anchor in its own vector
    np.testing.assert_allclose(s.score, s.anchor[vec.owner, vec.slot_of_row])
    # and the error estimate the policy reads: rng has one score, alpha (e_i - q95)+, except on the
    # other anchors of a vector with a range beyond the biases the network trained on (scored again)
    (scale,) = rng_model.error_scales_
    raw = scale.error(s.anchor)
    beyond = np.max(raw, axis=1) > rng_model.config_.max_bias
    assert 0 < beyond.sum() < 0.2 * len(beyond)  # case B's metal plate: biases up to 7 m
    row_raw = raw[vec.owner, vec.slot_of_row]
    as_is = ~beyond[vec.owner] | (row_raw == np.max(raw, axis=1)[vec.owner])
    np.testing.assert_allclose(s.error[as_is], row_raw[as_is])
    assert np.all(s.error[~as_is] < row_raw[~as_is])
    assert 0.5 < scale.alpha < 2.0 and np.nanmax(s.error) > 0.5


def test_a_range_beyond_the_trained_biases_does_not_leak_into_the_others(rng_model) -> None:
    rec = simulate_campaign("nominal", 78)
    x = rec.ranges.range[build_vectors(rec, window=rng_model.config_.window).rows]
    clean = rng_model.anchor_errors(x)
    bad = x.copy()
    bad[:, 2] += 6.0  # twice the largest bias the network trained on
    e, _ = rng_model.anchor_scores(bad)
    (scale,) = rng_model.error_scales_
    raw = scale.error(e)
    err = rng_model.anchor_errors(bad)
    assert np.all(err[:, 2] == raw[:, 2]) and np.median(err[:, 2]) > 4.0  # its own estimate stays
    others = np.delete(np.arange(x.shape[1]), 2)
    leak, left = np.mean(raw[:, others]), np.mean(err[:, others])
    # Measured: 0.32 m leaked on average, 4 mm left after re-scoring (1 mm on the clean vectors)
    assert leak > 0.1 and left < 0.05 * leak and left < 0.01 + np.mean(clean[:, others])
    np.testing.assert_array_equal(rng_model.anchor_errors(bad[:7]), err[:7])  # row by row: any batch


def test_an_anchor_left_out_of_its_own_reconstruction_shows_its_whole_error(rng_model) -> None:
    rec = simulate_campaign("nominal", 78)
    x = rec.ranges.range[build_vectors(rec, window=rng_model.config_.window).rows]
    bad = x.copy()
    bad[:, 1] += 0.5
    clean, held = rng_model.held_out_errors(x), rng_model.held_out_errors(bad)
    # The other anchors say what anchor 1 should read: its 0.5 m shows nearly whole, where its own
    # reconstruction (which sees the error among its inputs) absorbs more of it.
    grew = np.median(held[:, 1] - clean[:, 1])
    own = np.median(rng_model.anchor_scores(bad)[0][:, 1] - rng_model.anchor_scores(x)[0][:, 1])
    assert grew > 0.35 and grew > own
    np.testing.assert_array_equal(rng_model.held_out_errors(bad[:5]), held[:5])  # row by row


def test_model_file_round_trip_and_bad_files(rng_model, cases, tmp_path: Path, capsys) -> None:
    path = rng_model.save(tmp_path / "m.pt")
    again = EPSNoDe.load(path)
    assert again.config_.corruption == rng_model.config_.corruption == 0.65  # how it was trained travels along
    rec = cases["case-c"]
    np.testing.assert_array_equal(again.score_recording(rec).score, rng_model.score_recording(rec).score)
    raw = path.read_bytes()

    (tmp_path / "truncated.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelError, match="not a readable epsnode model"):
        EPSNoDe.load(tmp_path / "truncated.pt")

    blob = torch.load(path, weights_only=True)
    blob["state_dict"]["encoder.0.weight"][0, 0] += 1.0
    torch.save(blob, tmp_path / "tampered.pt")
    with pytest.raises(ModelError, match="checksum mismatch"):
        EPSNoDe.load(tmp_path / "tampered.pt")

    blob = torch.load(path, weights_only=True)
    blob["config"]["e2"] = 40  # a config that does not describe these weights, checksum made consistent
    from novelty.detector import _digest

    blob["sha256"] = _digest({k: v for k, v in blob.items() if k not in ("format", "version", "sha256")})
    torch.save(blob, tmp_path / "mismatch.pt")
    with pytest.raises(ModelError, match="config does not match the weights"):
        EPSNoDe.load(tmp_path / "mismatch.pt")

    blob = torch.load(path, weights_only=True)
    del blob["error_scales"]  # a file from another version: consistent checksum, a field missing
    blob["sha256"] = _digest({k: v for k, v in blob.items() if k not in ("format", "version", "sha256")})
    torch.save(blob, tmp_path / "old.pt")
    with pytest.raises(ModelError, match="lacks 'error_scales'"):
        EPSNoDe.load(tmp_path / "old.pt")

    blob = torch.load(path, weights_only=True)
    blob["error_scales"].append({"alpha": 1.0, "offset": 0.0})  # rng has one score, not two
    blob["sha256"] = _digest({k: v for k, v in blob.items() if k not in ("format", "version", "sha256")})
    torch.save(blob, tmp_path / "scales.pt")
    with pytest.raises(ModelError, match="2 error scales for the rng variant"):
        EPSNoDe.load(tmp_path / "scales.pt")

    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(ModelError, match="not an epsnode model"):
        EPSNoDe.load(tmp_path / "other.pt")

    rc, out, err = run_cli(capsys, "score", tmp_path / "tampered.pt", tmp_path / "nope", "--out", tmp_path / "s")
    assert rc == 2 and "checksum mismatch" in err and err.count("\n") == 1
    assert not (tmp_path / "s").exists()


def test_same_seed_same_model(nominal) -> None:
    a = EPSNoDe("rng", epochs=20, seed=3).fit(nominal[:2])
    b = EPSNoDe("rng", epochs=20, seed=3).fit(nominal[:2])
    c = EPSNoDe("rng", epochs=20, seed=4).fit(nominal[:2])
    for k, v in a.model_.state_dict().items():
        assert torch.equal(v, b.model_.state_dict()[k])
    assert not torch.equal(a.model_.state_dict()["encoder.0.weight"], c.model_.state_dict()["encoder.0.weight"])


def test_ma_and_pca_features(nominal) -> None:
    rec = nominal[0]
    vec = build_vectors(rec)
    ma = Features("ma", 4)
    x, keep = ma.transform(rec, vec)
    assert x.shape == (len(keep), 4 * 13) and ma.n_features == 52
    np.testing.assert_array_equal(x[:, ma.range_columns], rec.ranges.range[vec.rows[keep]])
    pca = Features("pca", 4).fit(nominal, [build_vectors(r) for r in nominal])
    x, _ = pca.transform(rec, vec)
    k = len(pca.pca_components)
    assert x.shape[1] == 4 + k and 2 <= k < 4 * CIR_LENGTH


def test_rng_fp_features_and_missing_power_columns(nominal) -> None:
    rec = nominal[0]
    vec = build_vectors(rec)
    f = Features("rng-fp", 4)
    x, keep = f.transform(rec, vec)
    rows = vec.rows[keep]
    assert x.shape == (len(keep), 8) and f.n_features == 8
    np.testing.assert_array_equal(x[:, f.range_columns], rec.ranges.range[rows])
    np.testing.assert_array_equal(x[:, f.power_columns], (rec.ranges.rx_power - rec.ranges.fp_power)[rows])
    assert [list(b) for b in f.blocks()] == [[0, 1], [2, 3], [4, 5], [6, 7]]
    cols = {k: v for k, v in rec.ranges.columns.items() if k != "fp_power"}
    bare = replace(rec, ranges=Table(rec.ranges.schema, cols))
    with pytest.raises(FeatureError, match="rng-fp variant needs the rx_power and fp_power"):
        f.transform(bare, vec)


def test_synthetic_nlos_only_lengthens_ranges_and_weakens_first_paths() -> None:
    f = Features("rng-fp", 4)
    scale = np.array([2.0, 1.5] * 4)
    corrupt = nlos_corruption(f, scale, share=0.5, max_bias=3.0)
    x = torch.zeros(20_000, 8)
    out = corrupt(x, torch.Generator().manual_seed(0))
    bias = out[:, f.range_columns].numpy() * 2.0  # back to metres
    deficit = out[:, f.power_columns].numpy() * 1.5  # dB
    hit = bias > 0
    assert np.all(bias >= 0) and torch.equal(x, torch.zeros(20_000, 8))  # the input is not modified
    assert bias[hit].min() >= MIN_BIAS - 1e-6 and bias[hit].max() <= 3.0 + 1e-5
    # Log-uniform: the median bias is the geometric mean of the range.
    assert np.median(bias[hit]) == pytest.approx(np.sqrt(MIN_BIAS * 3.0), rel=0.05)
    np.testing.assert_array_equal(hit, deficit > 0)  # a blocked range's first path weakens with it
    assert deficit[hit].min() >= POWER_DEFICIT_RANGE[0] - 1e-5 and deficit[hit].max() <= POWER_DEFICIT_RANGE[1] + 1e-5
    per_vector = hit.sum(axis=1)
    assert np.mean(per_vector > 0) == pytest.approx(0.5, abs=0.02)  # the share of corrupted vectors
    # 1..4 anchors per corrupted vector, each count equally often.
    counts = np.bincount(per_vector[per_vector > 0], minlength=5)[1:] / np.sum(per_vector > 0)
    np.testing.assert_allclose(counts, 0.25, atol=0.02)


def test_rng_fp_finds_the_blocked_ranges_of_a_trajectory() -> None:
    # Case B's plate hides all four anchors at once: ranges alone cannot say which are off or by how
    # much, the first-path power deficit can. "Missed": a range biased by > 0.5 m whose calibrated
    # error estimate (what the novelty policy reads) is under half its bias (so the filter would trust it).
    paths = ("lawnmower", "loop")
    train = [simulate_trajectory("nominal", 100 + k, path=p, duration=60.0) for k, p in enumerate(paths)]
    rec = simulate_trajectory("case-b", 3, duration=60.0)
    bias = rec.ranges.bias
    blocked = bias > 0.5
    auroc, missed = {}, {}
    for v, epochs in (("rng", 100), ("rng-fp", 300)):  # measured: 0.975 / 60 of 96 and 0.997 / 0 of 96
        det = EPSNoDe(v, epochs=epochs, seed=0).fit(train)
        s = det.score_recording(rec)
        estimate = s.error
        auroc[v] = bias_detection(rec, s)["auroc"]
        missed[v] = int(np.sum(blocked & (estimate < 0.5 * bias)))
    assert blocked.sum() > 50
    assert auroc["rng-fp"] >= 0.98 and auroc["rng-fp"] > auroc["rng"], auroc
    assert missed["rng-fp"] <= 0.1 * blocked.sum() and missed["rng"] >= 0.3 * blocked.sum(), missed


def test_ma_peaks_known_answer() -> None:
    w = np.zeros((1, CIR_LENGTH))
    for pos, amp in [(CIR_PRE, 10.0), (CIR_PRE + 20, 6.0), (CIR_PRE + 41, 3.0)]:
        w[0, pos] = amp  # single-sample spikes: the 2-period average peaks between pos-1 and pos
    f = ma_peaks(w)
    amps, delays = f[0, :6], f[0, 6:]
    np.testing.assert_allclose(amps[:3], [5.0, 3.0, 1.5])
    np.testing.assert_allclose(delays[:3], [-0.5, 19.5, 40.5])
    np.testing.assert_array_equal(amps[3:], 0.0)  # fewer than six peaks: padded
    np.testing.assert_array_equal(delays[3:], CIR_LENGTH)


def test_trajectory_vectors_mark_missing_anchors() -> None:
    rec = simulate_trajectory("nominal", 5, duration=10.0)
    keep = ~((rec.ranges.anchor_id == 3) & (rec.ranges.t > 4.0) & (rec.ranges.t < 6.0))  # a 2 s outage
    rec = rec.subset(keep)
    vec = build_vectors(rec, window=0.5)
    t = rec.ranges.t
    inside = (t > 4.6) & (t < 6.0)
    assert not vec.complete[inside].any()
    assert vec.complete[(t > 1) & (t < 4)].all()
    slot3 = rec.anchor_index(np.array([3]))[0]
    assert np.all(vec.rows[inside, slot3] == -1) and np.all(np.isnan(vec.age[inside, slot3]))
    ok = vec.complete
    assert np.all(vec.age[ok] <= 0.5)


def test_kl_divergence() -> None:
    pts = np.array([(x, y) for y in range(4) for x in range(5)], float)
    a = np.linspace(0, 1, 20)
    assert map_kl(pts, a, a) == pytest.approx(0.0, abs=1e-9)
    assert map_kl(pts, a, a[::-1]) > 0.1
    p = map_pdf(pts, a)
    assert p.sum() == pytest.approx(1.0) and len(p) == (4 * 4 + 1) * (4 * 3 + 1)
    assert kl_divergence([0.5, 0.5], [0.9, 0.1]) == pytest.approx(0.5 * np.log(0.5 / 0.9) + 0.5 * np.log(0.5 / 0.1))


def test_map_divergence_rewards_the_better_map(rng_model, cases) -> None:
    rec = cases["case-b"]
    s = rng_model.score_recording(rec)
    kl = map_divergence(rec, s)
    maps = grid_maps(rec, s)
    assert kl < map_kl(maps.points, maps.truth, np.roll(maps.e_total, 17))


def test_detection_metrics_known_answer() -> None:
    d = detection(np.array([0.1, 0.2, 0.8, 0.9, np.nan]), np.array([False, False, True, True, True]))
    assert d["auroc"] == 1.0 and d["ap"] == 1.0 and d["n"] == 4


def test_search_is_resumable(nominal, tmp_path: Path, capsys) -> None:
    recs = []
    for i, r in enumerate(nominal[:2]):
        r.save(tmp_path / f"n{i}")
        recs.append(tmp_path / f"n{i}")
    args = [
        "search",
        *recs,
        "--features",
        "rng",
        "--limit",
        "2",
        "--epochs",
        "5",
        "--workers",
        "1",
        "--out",
        tmp_path / "s",
    ]
    rc, out, _ = run_cli(capsys, *args)
    assert rc == 0 and "EPSNoDe_RNG | 5 | 20 |" in out
    lines = (tmp_path / "s" / "results.jsonl").read_text().splitlines()
    assert len(lines) == 2
    rc, out2, _ = run_cli(capsys, *args)
    assert rc == 0 and out2 == out
    assert (tmp_path / "s" / "results.jsonl").read_text().splitlines() == lines  # nothing retrained
    assert {json.loads(x)["batch_size"] for x in lines} == {16}
    # Table 1's grid has the paper's variants only
    rc, _, err = run_cli(capsys, "search", *recs, "--features", "rng-fp", "--out", tmp_path / "t")
    assert rc == 2 and "invalid choice: 'rng-fp'" in err and err.count("\n") == 1


def test_kolakowski_links(kolakowski_recording) -> None:
    d = link_split_detection(kolakowski_recording, "rng", splits=2, epochs=60)
    for k in ("los_vs_nlos", "los_vs_ndp"):
        assert 0.0 <= d[k]["mean"] <= 1.0 and len(d[k]["splits"]) == 2
    # No-direct-path links are far longer than their geometry says: even ranges alone separate them.
    assert d["los_vs_ndp"]["mean"] > 0.6
