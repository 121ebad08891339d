"""The nominal radio map (data/radiomap.py): fitted from ground truth, read by the filter, kept in the model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from data.errors import UserError
from data.radiomap import RadioMap, fit_radio_map, map_samples
from data.sim import load_scenario, simulate_trajectory
from eval.pipeline import run
from localization import kernel
from localization.ekf import localize
from tests.helpers import run_cli, tiny_recording


def _ate(rec, res) -> float:
    gt = rec.ground_truth
    x, y = np.interp(res.t, gt.t, gt.x), np.interp(res.t, gt.t, gt.y)
    return float(np.sqrt(np.mean((res.position[:, 0] - x) ** 2 + (res.position[:, 1] - y) ** 2)))


@pytest.fixture(scope="module")
def room():
    """A generated tuning room: nominal training trajectories, and a nominal run of another seed."""
    sc = load_scenario("generate:1000")
    train = [simulate_trajectory(sc, 100 + k, path=p, duration=40.0) for k, p in enumerate(("lawnmower", "loop"))]
    return train, simulate_trajectory(sc, 0, path="lawnmower", duration=40.0)


def _with_errors(n: int, field) -> tuple:
    """A small recording whose every range is the true distance plus ``field(x)`` of the tag's x."""
    rec = tiny_recording(n)
    gt, r = rec.ground_truth, rec.ranges
    x, y = np.interp(r.t, gt.t, gt.x), np.interp(r.t, gt.t, gt.y)
    a = rec.anchor_positions[rec.anchor_index(r.anchor_id)]
    true = np.sqrt((x - a[:, 0]) ** 2 + (y - a[:, 1]) ** 2 + (rec.tag_height - a[:, 2]) ** 2)
    return replace(rec, ranges=r.with_columns(range=true + field(x), true_range=true)), field(x)


def test_a_known_error_field_is_recovered_and_unvisited_places_get_none() -> None:
    rec, field = _with_errors(399, lambda x: 0.05 + 0.02 * x)  # the same for every anchor
    aid, tx, ty, e = map_samples(rec)
    assert np.allclose(e, field, atol=1e-9)
    m = fit_radio_map([rec], prior_ranges=0.0)
    inner = np.abs(tx - np.median(tx)) < 0.3 * np.ptp(tx)
    assert np.allclose(m.at(aid[inner], tx[inner], ty[inner]), field[inner], atol=0.01)
    # With the prior, a place 4 bandwidths from any training range gets no correction; a visited one keeps its sign.
    shrunk = fit_radio_map([rec])
    far = shrunk.at(aid[:1], np.array([shrunk.origin[0]]), np.array([shrunk.origin[1]]))
    assert abs(far[0]) < 1e-3
    near = shrunk.at(aid[inner], tx[inner], ty[inner])
    assert np.all((near > 0.2 * field[inner]) & (near <= field[inner] + 1e-9))


def test_a_recording_without_ground_truth_has_no_map() -> None:
    with pytest.raises(UserError, match="ground truth"):
        fit_radio_map([replace(tiny_recording(), ground_truth=None)])


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-1.0, 5.0), st.floats(-1.0, 5.0), st.integers(0, 2), st.integers(0, 2**31 - 1)
)  # fmt: skip
def test_the_filter_reads_the_map_as_the_map_reads_itself(px: float, py: float, slot: int, seed: int) -> None:
    g = np.random.default_rng(seed).normal(0, 0.1, (3, 9, 7))
    m = RadioMap(np.array([4, 5, 6]), np.array([0.2, -0.3]), 0.5, g)
    compiled = kernel.map_value(np.ascontiguousarray(g), np.array([0.2, -0.3, 0.5]), slot, px, py)
    assert compiled == pytest.approx(m.at(np.array([4 + slot]), np.array([px]), np.array([py]))[0], abs=1e-12)


def test_a_constant_map_corrects_every_range_by_its_value() -> None:
    rec, _ = _with_errors(300, lambda x: np.full(len(x), 0.07))
    ids = rec.anchor_ids
    m = RadioMap(ids, np.array([-10.0, -10.0]), 1.0, np.full((len(ids), 30, 30), 0.07))
    mapped, plain = localize(rec, "map+fixed", radio_map=m), localize(rec, "fixed")
    assert np.allclose(mapped.diagnostics["bias_correction"], 0.07)
    assert np.allclose(plain.diagnostics["bias_correction"], 0.0)
    assert np.allclose(mapped.diagnostics["innovation"][-50:], 0.0, atol=0.01)
    assert _ate(rec, mapped) < 0.5 * _ate(rec, plain)
    with pytest.raises(UserError, match="needs a radio map"):
        localize(rec, "map+fixed")


def test_the_map_of_a_room_halves_the_error_the_filter_cannot_average(room) -> None:
    train, test = room
    m = fit_radio_map(train)
    plain, mapped = run(test, "gating"), localize(test, "map+gating", radio_map=m)
    assert _ate(test, mapped) < 0.75 * _ate(test, plain)
    # What the map removed is the part of each range's error that belongs to the place.
    aid, x, y, e = map_samples(test)
    los = test.ranges.los[np.isfinite(test.ranges.range)] == 1
    rest = e - m.at(aid, x, y)
    assert np.sqrt(np.mean(rest[los] ** 2)) < 0.85 * np.sqrt(np.mean(e[los] ** 2))


def test_the_map_knows_where_it_knows() -> None:
    rec, field = _with_errors(399, lambda x: 0.05 + 0.02 * x)
    aid, tx, ty, e = map_samples(rec)
    m = fit_radio_map([rec])
    # tau^2: the mean square of the place's own error at the training ranges (no noise here: e itself).
    np.testing.assert_allclose(m.spread, np.mean(field**2), rtol=0.05)
    var = m.variance()
    # Where the survey never went (the grid's corner, 4 bandwidths away), the whole spread; where
    # it went often, a small share of it: tau^2 n0 / (n + n0).
    np.testing.assert_allclose(var[:, 0, 0], m.spread, rtol=1e-6)
    k = 0
    i, j = np.unravel_index(np.argmax(m.density[k]), m.density[k].shape)
    n = m.density[k, i, j]
    assert n > 5 and var[k, i, j] == pytest.approx(m.spread[k] * 5 / (n + 5)) and var[k, i, j] < 0.5 * m.spread[k]
    assert 0.0 < m.covered() < 1.0
    back = RadioMap.from_state(m.state())
    assert np.array_equal(back.variance(), var) and back.covered() == m.covered()


def test_map_var_adds_the_maps_variance_to_r_where_the_map_corrects() -> None:
    rec, _ = _with_errors(300, lambda x: np.full(len(x), 0.07))
    ids = rec.anchor_ids
    shape = (len(ids), 40, 40)
    # A map that knows nothing anywhere (density 0): its variance is the spread everywhere.
    m = RadioMap(ids, np.array([-10.0, -10.0]), 1.0, np.zeros(shape), np.zeros(shape), np.full(len(ids), 0.04))
    plain, wide = localize(rec, "map+fixed", radio_map=m), localize(rec, "map+map-var+fixed", radio_map=m)
    # (each against the range sigma its own run went on: the told one, or the learned one once the
    # log overruled it, which learns from innovations whose S holds the map's variance)
    np.testing.assert_allclose(plain.diagnostics["R"], plain.diagnostics["sigma"] ** 2, rtol=1e-12)
    np.testing.assert_allclose(wide.diagnostics["R"], wide.diagnostics["sigma"] ** 2 + 0.04, rtol=1e-12)
    with pytest.raises(UserError, match="needs a radio map"):
        localize(rec, "map-var+fixed")


def test_state_round_trip_and_bad_grids() -> None:
    m = RadioMap(np.array([1, 2]), np.array([0.0, 1.0]), 0.1, np.zeros((2, 3, 4)))
    back = RadioMap.from_state(m.state())
    assert np.array_equal(back.bias, m.bias) and back.spacing == m.spacing
    assert back.density is None and not back.variance().any() and back.covered() == 1.0  # a map by hand: exact
    with pytest.raises(UserError, match="together"):
        RadioMap(np.array([1, 2]), np.zeros(2), 0.1, np.zeros((2, 3, 4)), density=np.zeros((2, 3, 4)))
    with pytest.raises(UserError, match="shape"):
        RadioMap(np.array([1, 2]), np.zeros(2), 0.1, np.zeros((3, 3, 4)))
    with pytest.raises(UserError, match="finite"):
        RadioMap(np.array([1]), np.zeros(2), 0.1, np.full((1, 3, 3), np.nan))


def test_the_model_keeps_its_map_and_chooses_its_policy(room, tmp_path, capsys) -> None:
    from novelty.detector import EPSNoDe

    train, test = room
    det = EPSNoDe("rng", epochs=2, seed=0).fit(train)
    assert det.radio_map_ is not None and det.default_policy == "map+novelty-mix+gating"
    back = EPSNoDe.load(det.save(tmp_path / "m.pt"))
    assert np.array_equal(back.radio_map_.bias, det.radio_map_.bias)
    assert np.array_equal(back.radio_map_.origin, det.radio_map_.origin)
    assert np.array_equal(back.radio_map_.variance(), det.radio_map_.variance())
    rc, out, _ = run_cli(capsys, "info", tmp_path / "m.pt")
    assert rc == 0 and "policy        map+novelty-mix+gating" in out
    assert f"covered       {det.radio_map_.covered():.0%} of its area" in out and out.count("bias spread") == len(
        det.radio_map_.anchor_ids
    )
    blind = EPSNoDe("rng", epochs=2, seed=0).fit([replace(r, ground_truth=None) for r in train])
    assert blind.radio_map_ is None and blind.default_policy == "novelty-mix+gating"
    assert EPSNoDe.load(blind.save(tmp_path / "blind.pt")).radio_map_ is None
    # The command line runs the model's policy unless told otherwise.
    test.save(tmp_path / "rec")
    rc, out, _ = run_cli(capsys, "localize", tmp_path / "rec", "--model", tmp_path / "m.pt", "--out", tmp_path / "run")
    assert rc == 0 and "policy map+novelty-mix+gating" in out
    blind_run = ("--model", tmp_path / "blind.pt", "--policy", "map+gating", "--out", tmp_path / "r2")
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", *blind_run)
    assert rc == 2 and "needs a radio map" in err and not (tmp_path / "r2").exists()


def test_a_mapped_run_is_filterpy_arithmetic_and_reads_the_map_at_its_prior_state(room) -> None:
    from localization.reference import filterpy_replay, held_inputs

    train, test = room
    m = fit_radio_map(train)
    res = localize(test, "map+gating", radio_map=m)
    x, P = filterpy_replay(test, res)
    np.testing.assert_allclose(res.x, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.P, P, rtol=0, atol=1e-9)
    wide = localize(test, "map+map-var+gating", radio_map=m)  # R from the map's variance: the same arithmetic
    x, P = filterpy_replay(test, wide)
    np.testing.assert_allclose(wide.x, x, rtol=0, atol=1e-9)
    assert np.mean(wide.diagnostics["R"]) > np.mean(res.diagnostics["R"])
    # Each range's correction is the map at the state it updated (the prior: the state before, moved
    # to the range's time), not at the state after.
    inputs, d = held_inputs(test, res), res.diagnostics
    k = np.flatnonzero(res.kind == 1)[1:200]
    k = k[res.t[k] > res.t[k - 1]]
    prior = np.array([res.motion.predict(res.x[j - 1], inputs[j], res.t[j] - res.t[j - 1])[0] for j in k])
    rows = np.searchsorted(np.flatnonzero(res.kind == 1), k)
    expected = m.at(d["anchor_id"][rows], prior[:, 0], prior[:, 1])
    np.testing.assert_allclose(d["bias_correction"][rows], expected, rtol=0, atol=1e-9)
    assert np.abs(expected).max() > 0.01
