"""The simulator's physics against known answers, in scenes built in code."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from data.sim.channel import WAVELENGTH
from data.sim.geometry import Box, fresnel_coverage, reflection_points
from data.sim.materials import MATERIALS
from data.sim.receiver import FULL_OFFSET
from data.sim.scenario import Grid, Radio, Robot, Scenario
from data.sim.simulate import Day, Simulator

METRES_PER_SAMPLE = 0.299792458 * 1.0016
BIG = 400.0  # a room this large is free space: every wall echo falls far outside the CIR window


def scene(*boxes: Box, diffuse: bool = False, size: float = BIG) -> Simulator:
    c = size / 2
    sc = Scenario(
        name="test",
        description="",
        size=(size, size, size),
        surfaces={k: MATERIALS["concrete"] for k in ("walls", "floor", "ceiling")},
        anchor_ids=np.array([1]),
        anchors=np.array([[c, c, c]]),
        furniture=(),
        obstacles=tuple(boxes),
        grid=Grid((c + 1, c + 1), (1, 1), 0.5),
        robot=Robot(tag_height=c, shield_db=0.0),
        radio=Radio(diffuse=diffuse),
    )
    return Simulator(sc, Day(0, np.zeros(1), 0.0, None))


def measure(sim: Simulator, tag: np.ndarray, n: int = 400, seed: int = 0, full: bool = False) -> dict:
    tags = np.tile(np.asarray(tag, float), (n, 1))
    return sim.measure(np.zeros(n, int), tags, np.random.default_rng(seed), full_cir=full)


@pytest.mark.parametrize("distance", [1.0, 3.0, 8.0, 15.0])
def test_free_space_los_range_error(distance: float) -> None:
    sim = scene()
    c = BIG / 2
    m = measure(sim, [c + distance * 0.6, c + distance * 0.8, c])
    assert m["found"].all()
    err = m["range"] - distance
    assert abs(err.mean()) <= 0.03
    assert 0.01 <= err.std() <= 0.05
    assert np.all(m["los"] == 1) and np.all(m["dp_detected"] == 1)
    np.testing.assert_allclose(m["bias"], err)


@pytest.mark.parametrize("diffuse", [False, True])
def test_metal_plate_hides_the_direct_path_and_the_bias_is_the_reflections_excess_path(diffuse: bool) -> None:
    # With the diffuse tail too: the 802.15.4a tail counts from the first arriving path (here the
    # echo), so it brings no energy from the blocked direct path's delay.
    c = BIG / 2
    anchor, tag = np.array([c, c, c]), np.array([c + 4.0, c, c])
    plate = Box("plate", (c + 2.0, c - 0.5, c - 0.5), (c + 2.01, c + 0.5, c + 0.5), MATERIALS["metal"])
    wall = Box("wall", (c - 1, c + 1.5, c - 3), (c + 6, c + 1.7, c + 3), MATERIALS["concrete"])
    sim = scene(plate, wall, diffuse=diffuse)
    m = measure(sim, tag)
    # The image method by hand: mirror the anchor in the wall's face y = c + 1.5.
    image = anchor.copy()
    image[1] = 2 * (c + 1.5) - anchor[1]
    excess = np.linalg.norm(tag - image) - 4.0
    assert np.all(m["dp_detected"] == 0) and np.all(m["los"] == 0)
    assert abs(np.median(m["bias"]) - excess) < METRES_PER_SAMPLE
    assert excess > 0.5  # the test means something: the echo is well behind the direct path


def test_bias_through_wood_grows_with_thickness() -> None:
    c = BIG / 2
    tag = [c + 5.0, c, c]
    biases = []
    for thickness in (0.0, 0.05, 0.10, 0.20, 0.40):
        boxes = (
            ()
            if thickness == 0
            else (Box("wood", (c + 2.0, c - 1, c - 1), (c + 2.0 + thickness, c + 1, c + 1), MATERIALS["wood"]),)
        )
        m = measure(scene(*boxes), tag)
        biases.append(np.mean(m["bias"]))
        # The slab delays the direct path by thickness * (n - 1) and the receiver still sees it.
        assert abs(np.mean(m["bias"]) - thickness * (MATERIALS["wood"].n - 1)) < 0.03
    assert all(b2 > b1 for b1, b2 in zip(biases, biases[1:], strict=False))


def test_cir_peaks_sit_at_the_path_delays() -> None:
    c = BIG / 2
    wall1 = Box("w1", (c - 1, c + 2.0, c - 3), (c + 6, c + 2.2, c + 3), MATERIALS["metal"])
    wall2 = Box("w2", (c - 1, c - 4.2, c - 3), (c + 6, c - 4.0, c + 3), MATERIALS["metal"])
    sim = scene(wall1, wall2)
    anchor, tag = np.array([c, c, c]), np.array([c + 4.0, c, c])
    m = measure(sim, tag, n=50, full=True)
    mean_cir = np.mean(m["cir"], axis=0)
    fp = np.median(m["fp_index"])
    assert abs(fp - (FULL_OFFSET + 24 + (4.0 / METRES_PER_SAMPLE) % 1)) < 0.5
    for face_y in (c + 2.0, c - 4.0):
        image = anchor.copy()
        image[1] = 2 * face_y - anchor[1]
        expected = fp + (np.linalg.norm(tag - image) - 4.0) / METRES_PER_SAMPLE
        k = int(round(expected))
        window = mean_cir[k - 3 : k + 4]
        peak = k - 3 + int(np.argmax(window))
        assert abs(peak - expected) <= 1.0
        assert mean_cir[peak] > 20 * np.median(mean_cir[:FULL_OFFSET])


def test_received_power_falls_with_distance_as_free_space() -> None:
    c = BIG / 2
    sim = scene()
    p = [np.mean(measure(sim, [c + d, c, c], n=100)["fp_power"]) for d in (2.0, 4.0, 8.0)]
    # Friis: -20 log10(2) = -6.02 dB per doubling of distance.
    np.testing.assert_allclose(np.diff(p), -6.02, atol=0.5)
    # At 1 m the first path is at the configured reference level.
    p1 = np.mean(measure(sim, [c + 1.0, c, c], n=100)["fp_power"])
    assert abs(p1 - (Radio().power_ref_dbm + 10 * np.log10(3 * 0.66))) < 3.0


def test_diffuse_tail_adds_energy_after_the_first_path() -> None:
    c = BIG / 2
    tag = [c + 4.0, c, c]
    dry = measure(scene(), tag, n=100, full=True)
    wet = measure(scene(diffuse=True), tag, n=100, full=True)
    k = int(np.median(dry["fp_index"]))
    late = slice(k + 10, k + 60)
    assert np.mean(wet["cir"][:, late]) > 3 * np.mean(dry["cir"][:, late])
    assert np.mean(wet["rx_power"]) > np.mean(dry["rx_power"]) + 0.5
    assert abs(np.mean(wet["bias"])) < 0.05  # in LOS the tail does not move the first path


def test_radio_defaults_are_dataclass_fields() -> None:
    # Scenario files may override exactly these keys (documented in the README).
    names = {f.name for f in dataclasses.fields(Radio)}
    assert {"snr_1m_db", "threshold", "range_noise_std", "diffuse"} <= names


def test_a_face_smaller_than_the_fresnel_zone_reflects_in_proportion_to_its_area() -> None:
    # Anchor and tag 2 m in front of a face, 1 m apart: the specular point is at the face's centre.
    a, b = np.array([[0.0, -0.5, 2.0]]), np.array([[0.0, 0.5, 2.0]])
    d = np.hypot(0.5, 2.0)
    r = np.sqrt(WAVELENGTH * d * d / (2 * d))  # first Fresnel zone radius at the specular point
    cos_theta = 2.0 / d

    def share(half: float) -> float:
        face = Box("f", (-half, -half, -0.1), (half, half, 0.0), MATERIALS["metal"]).faces()[5]  # z+
        p, ok = reflection_points(face, a, b)
        assert ok.all()
        return float(fresnel_coverage(face, a, b, p, WAVELENGTH)[0])

    assert share(5.0) == 1.0  # a wall covers the zone: the image method as it is
    # A small plate: the zone's extent is r across the plane of incidence, r / cos(theta) along it.
    assert share(0.02) == pytest.approx((0.04 / (2 * r)) * (0.04 / (2 * r / cos_theta)), rel=1e-9)
    assert share(0.02) < share(0.05) < share(0.2) < 1.0
