"""The UWB channel between an anchor and the tag: specular paths and the diffuse tail.

Specular paths
    The direct path, free or crossing boxes (attenuated and delayed by each material it crosses,
    or blocked by metal), and first-order reflections on the room's six surfaces and on every face
    of every box, found by the image method. Amplitudes follow free-space (Friis) path loss on the
    unfolded length, the surface's normal-incidence reflection coefficient, the share of the first
    Fresnel zone that the face covers (a 30 cm cabinet side is no mirror for a grazing ray), and
    the losses of whatever boxes each leg crosses.

Diffuse tail
    The IEEE 802.15.4a channel model's Saleh-Valenzuela clusters (Molisch et al., "IEEE 802.15.4a
    channel model - final report", 2005) with its indoor office parameters: CM3 (LOS) when the direct
    path is clear, CM4 (NLOS) when it crosses a box; in CM4 the first cluster rises as
    (1 - chi exp(-tau/gamma_rise)) exp(-tau/gamma_1). Rays are dense (lambda >> 1/Ts), so the tail is
    drawn on the sampling grid as complex Gaussian taps whose power follows the power delay profile.
    The tail is static at a place (seeded by the anchor and the tag's 25 cm cell), with a share that
    changes from day to day, and its energy falls with distance as d^-n with the model's exponents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data.sim.geometry import Box, Face, fresnel_coverage, reflection_points, segment_box_lengths
from data.sim.materials import CARRIER_HZ, C
from data.sim.scenario import Radio

WAVELENGTH = C / CARRIER_HZ
_TOUCH = 1e-6  # a leg that only touches a box (its own reflecting face) does not cross it


@dataclass(frozen=True)
class SVParams:
    """Saleh-Valenzuela parameters of the IEEE 802.15.4a model (times in ns)."""

    cluster_rate: float  # Lambda [1/ns]
    mean_clusters: float  # L-bar
    cluster_decay: float  # Gamma
    ray_decay: float  # gamma_0
    ray_decay_slope: float  # k_gamma
    cluster_shadow_db: float  # sigma_cluster
    path_loss_exponent: float  # n
    chi: float = 0.0  # first-cluster rise (NLOS office only)
    gamma_rise: float = 1.0
    gamma_1: float = 1.0


CM3_OFFICE_LOS = SVParams(0.016, 5.4, 14.6, 6.4, 0.0, 3.0, 1.63)
CM4_OFFICE_NLOS = SVParams(0.19, 3.0, 19.8, 11.2, 0.11, 3.0, 3.07, chi=0.86, gamma_rise=15.21, gamma_1=11.84)


@dataclass
class Paths:
    """Specular paths of M anchor-tag links: P paths each (absent ones have gain 0)."""

    length: np.ndarray  # (M, P) electrical length [m], material delays included
    gain: np.ndarray  # (M, P) complex amplitude
    names: list[str]  # (P,) "direct", "room.z-" (floor), "desk.y+", ...
    distance: np.ndarray  # (M,) geometric anchor-tag distance
    direct_blocked: np.ndarray  # (M,) metal on the direct path
    obstructed: np.ndarray  # (M,) any box on the direct path (NLoS)


class BoxSet:
    """The boxes of a scene as arrays, for vectorised transmission through all of them."""

    def __init__(self, boxes: tuple[Box, ...]):
        self.boxes = boxes
        self.lo = np.array([b.lo for b in boxes], float).reshape(-1, 3)
        self.hi = np.array([b.hi for b in boxes], float).reshape(-1, 3)
        mats = [b.material for b in boxes]
        self.metal = np.array([m.metal for m in mats], bool)
        self.n_minus_1 = np.array([0.0 if m.metal else m.n - 1.0 for m in mats])
        self.alpha = np.array([0.0 if m.metal else m.attenuation_db_per_m for m in mats])
        self.interface = np.array([0.0 if m.metal else m.interface_loss_db for m in mats])

    def transmission(self, a: np.ndarray, b: np.ndarray):
        """For segments a→b: (blocked, loss_db, excess_m, crosses_any)."""
        m = len(a)
        if len(self.boxes) == 0:
            z = np.zeros(m)
            return z.astype(bool), z, z, z.astype(bool)
        lengths = segment_box_lengths(a, b, self.lo, self.hi)
        hit = lengths > _TOUCH
        lengths = np.where(hit, lengths, 0.0)
        blocked = np.any(hit & self.metal, axis=1)
        loss = lengths @ self.alpha + hit @ self.interface
        excess = lengths @ self.n_minus_1
        return blocked, loss, excess, hit.any(axis=1)


def specular_paths(
    anchors: np.ndarray, tags: np.ndarray, boxes: BoxSet, faces: list[Face], below_loss_db: float = 0.0
) -> Paths:
    """Direct path and first-order reflections for each row of ``anchors``/``tags`` (M, 3).

    ``below_loss_db`` is lost by a path that reaches the tag from below its horizontal plane: a
    ground robot's chassis shields its top-mounted tag from the floor.
    """
    m = len(tags)
    distance = np.linalg.norm(tags - anchors, axis=1)
    blocked, loss, excess, obstructed = boxes.transmission(anchors, tags)
    lengths = [distance + excess]
    gains = [np.where(blocked, 0.0, 10 ** (-loss / 20) / np.maximum(distance, 1e-3))]
    names = ["direct"]
    for face in faces:
        p, ok = reflection_points(face, anchors, tags)
        idx = np.flatnonzero(ok)
        g = np.zeros(m)
        length = np.zeros(m)
        if len(idx):
            a, t, q = anchors[idx], tags[idx], p[idx]
            b1, l1, e1, _ = boxes.transmission(a, q)
            b2, l2, e2, _ = boxes.transmission(q, t)
            unfolded = np.linalg.norm(q - a, axis=1) + np.linalg.norm(t - q, axis=1)
            length[idx] = unfolded + e1 + e2
            shield = np.where(q[:, 2] < t[:, 2], below_loss_db, 0.0)
            share = fresnel_coverage(face, a, t, q, WAVELENGTH)
            g[idx] = np.where(
                b1 | b2, 0.0, share * face.material.reflection * 10 ** (-(l1 + l2 + shield) / 20) / unfolded
            )
        lengths.append(length)
        gains.append(g)
        names.append(face.name)
    length = np.column_stack(lengths)
    amplitude = np.column_stack(gains) * (WAVELENGTH / (4 * np.pi))
    gain = amplitude * np.exp(-2j * np.pi * length / WAVELENGTH)
    return Paths(length, gain, names, distance, blocked, obstructed)


def _pdp(params: SVParams, rng: np.random.Generator, n: int, ts_ns: float, nlos: bool, onset_ns: float) -> np.ndarray:
    """A normalised power delay profile on n samples of ts_ns, one random cluster realisation.

    In LOS the dense rays build up over ``onset_ns`` after the direct path (scatterers have to add
    some path length); NLOS uses the model's own first-cluster rise.
    """
    tau = np.arange(n) * ts_ns
    n_clusters = max(1, rng.poisson(params.mean_clusters))
    arrivals = np.concatenate([[0.0], np.cumsum(rng.exponential(1.0 / params.cluster_rate, n_clusters - 1))])
    pdp = np.zeros(n)
    for k, t_l in enumerate(arrivals):
        shadow = 10 ** (rng.normal(0.0, params.cluster_shadow_db) / 10)
        energy = np.exp(-t_l / params.cluster_decay) * shadow
        rel = tau - t_l
        on = rel >= 0
        if nlos and k == 0:
            shape = (1 - params.chi * np.exp(-rel[on] / params.gamma_rise)) * np.exp(-rel[on] / params.gamma_1)
        else:
            shape = np.exp(-rel[on] / (params.ray_decay_slope * t_l + params.ray_decay))
        pdp[on] += energy * shape
    if not nlos and onset_ns > 0:
        pdp *= 1.0 - np.exp(-tau / onset_ns)
    return pdp / pdp.sum()


def diffuse_taps(
    anchor_ids: np.ndarray,
    tags: np.ndarray,
    distance: np.ndarray,
    obstructed: np.ndarray,
    n: int,
    radio: Radio,
    place_seed: int,
    day_seed: int,
    day_weight: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Complex diffuse taps (M, n), one per sample; the receiver puts tap 0 at the first arriving path."""
    m = len(tags)
    out = np.zeros((m, n), complex)
    if not radio.diffuse or m == 0:
        return out
    cells = np.floor(tags / 0.25).astype(np.int64)
    keys = np.column_stack([anchor_ids, cells, obstructed.astype(np.int64)])
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    static = np.empty((len(uniq), n), complex)
    daily = np.empty((len(uniq), n), complex)
    for u, key in enumerate(uniq):
        nlos = bool(key[-1])
        params = CM4_OFFICE_NLOS if nlos else CM3_OFFICE_LOS
        place = np.random.default_rng(np.random.SeedSequence([place_seed, *(int(k) + 2**31 for k in key)]))
        pdp = _pdp(params, place, n, radio.sample_ns, nlos, radio.diffuse_onset_ns)
        day = np.random.default_rng(np.random.SeedSequence([day_seed, *(int(k) + 2**31 for k in key)]))
        amp = np.sqrt(pdp / 2)
        static[u] = amp * (place.standard_normal(n) + 1j * place.standard_normal(n))
        daily[u] = amp * (day.standard_normal(n) + 1j * day.standard_normal(n))
    w = np.sqrt(1.0 - day_weight**2)
    taps = w * static[inverse] + day_weight * daily[inverse]
    # A little temporal fading from sample to sample (people moving, the robot's own body).
    fading = 0.1
    amp = np.abs(static[inverse]) + 1e-30
    taps = np.sqrt(1 - fading**2) * taps + fading * amp * (
        rng.standard_normal((m, n)) + 1j * rng.standard_normal((m, n))
    )
    exponent = np.where(obstructed, CM4_OFFICE_NLOS.path_loss_exponent, CM3_OFFICE_LOS.path_loss_exponent)
    below_db = np.where(obstructed, radio.diffuse_nlos_db, radio.diffuse_los_db)
    energy = (WAVELENGTH / (4 * np.pi)) ** 2 * 10 ** (-below_db / 10) / np.maximum(distance, 0.1) ** exponent
    return taps * np.sqrt(energy)[:, None]
