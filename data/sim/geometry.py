"""Axis-aligned boxes and the ray geometry the channel model needs, vectorised over many rays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data.sim.materials import Material


@dataclass(frozen=True)
class Box:
    """An axis-aligned box [lo, hi] of one material (a wall, a desk, a metal plate, a person)."""

    name: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    material: Material

    def contains(self, p: np.ndarray) -> np.ndarray:
        p = np.atleast_2d(p)
        return np.all((p >= np.array(self.lo)) & (p <= np.array(self.hi)), axis=1)

    def horizontal_gap(self, xy: np.ndarray) -> np.ndarray:
        """Distance in the floor plane from each point (n, 2) to the box's footprint (0 above it)."""
        lo, hi = np.array(self.lo[:2]), np.array(self.hi[:2])
        return np.linalg.norm(np.maximum(0.0, np.maximum(lo - xy, xy - hi)), axis=1)

    def faces(self) -> list[Face]:
        lo, hi = np.array(self.lo, float), np.array(self.hi, float)
        out = []
        for axis in range(3):
            for value, outward in ((lo[axis], -1.0), (hi[axis], 1.0)):
                out.append(
                    Face(
                        axis,
                        float(value),
                        lo,
                        hi,
                        outward,
                        self.material,
                        f"{self.name}.{'xyz'[axis]}{'-+'[outward > 0]}",
                    )
                )
        return out


@dataclass(frozen=True)
class Face:
    """A rectangle on the plane x[axis] = value, bounded by the box's other two extents."""

    axis: int
    value: float
    lo: np.ndarray
    hi: np.ndarray
    normal_sign: float  # +1: reflects rays coming from the side x[axis] > value
    material: Material
    name: str

    def mirror(self, p: np.ndarray) -> np.ndarray:
        q = np.array(p, dtype=float, copy=True)
        q[..., self.axis] = 2.0 * self.value - q[..., self.axis]
        return q


def segment_box_lengths(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Length of each segment a[i]→b[i] inside each box (slab method).

    a, b: (M, 3); lo, hi: (K, 3). Returns (M, K) lengths [m] (0 where the segment misses).
    """
    a = a[:, None, :]
    d = (b - a[:, 0, :])[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (lo[None] - a) * inv
        t2 = (hi[None] - a) * inv
    tmin = np.minimum(t1, t2)
    tmax = np.maximum(t1, t2)
    # A ray parallel to a slab is inside it for all t or for none.
    parallel = d == 0
    inside = (a >= lo[None]) & (a <= hi[None])
    tmin = np.where(parallel, np.where(inside, -np.inf, np.inf), tmin)
    tmax = np.where(parallel, np.where(inside, np.inf, -np.inf), tmax)
    enter = np.clip(tmin.max(axis=2), 0.0, 1.0)
    leave = np.clip(tmax.min(axis=2), 0.0, 1.0)
    frac = np.maximum(leave - enter, 0.0)
    return frac * np.linalg.norm(d, axis=2)


def reflection_points(face: Face, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Specular reflection of a→b on ``face`` by the image method.

    Returns the reflection points (M, 3) and a mask of rays for which the reflection exists: both
    ends on the face's reflecting side and the point inside the rectangle.
    """
    ax, v = face.axis, face.value
    side_a = (a[:, ax] - v) * face.normal_sign
    side_b = (b[:, ax] - v) * face.normal_sign
    ok = (side_a > 1e-9) & (side_b > 1e-9)
    image = face.mirror(a)
    d = b - image
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (v - image[:, ax]) / d[:, ax]
        p = image + t[:, None] * d
    others = [i for i in range(3) if i != ax]
    for i in others:
        ok &= (p[:, i] >= face.lo[i]) & (p[:, i] <= face.hi[i])
    return p, ok


def fresnel_coverage(face: Face, a: np.ndarray, b: np.ndarray, p: np.ndarray, wavelength: float) -> np.ndarray:
    """Share of the first Fresnel zone of the reflection a→p→b that lies on ``face`` (0..1), per ray.

    The image method treats a face as an infinite mirror; a face smaller than the first Fresnel zone
    (radius sqrt(lambda d1 d2 / (d1 + d2)) across the ray, stretched by 1/cos(theta) along the plane
    of incidence on the face) reflects, to first order in physical optics, in proportion to the
    part of the zone it covers. The zone is the ellipse's bounding extent along the face's two
    axes, and the share is the product of the two one-dimensional overlaps.
    """
    ax = face.axis
    d1 = np.linalg.norm(p - a, axis=1)
    d2 = np.linalg.norm(b - p, axis=1)
    r = np.sqrt(wavelength * d1 * d2 / np.maximum(d1 + d2, 1e-9))
    ray = (b - p) / np.maximum(d2, 1e-9)[:, None]  # outgoing direction; its normal part is cos(theta)
    cos_theta = np.maximum(np.abs(ray[:, ax]), 1e-3)
    along = ray.copy()
    along[:, ax] = 0.0  # the plane of incidence meets the face along this direction
    norm = np.linalg.norm(along, axis=1)
    # At normal incidence the zone is a circle: any in-face direction will do.
    along = np.where(norm[:, None] > 1e-9, along / np.maximum(norm, 1e-9)[:, None], 0.0)
    share = np.ones(len(p))
    for i in (k for k in range(3) if k != ax):
        j = 3 - ax - i  # the face's other in-plane axis
        e1 = along[:, i]
        e2 = along[:, j]  # the in-face direction perpendicular to 'along' has component +-e_j on axis i
        half = np.sqrt((r / cos_theta * e1) ** 2 + (r * e2) ** 2)
        half = np.where(norm > 1e-9, half, r)
        lo = np.maximum(p[:, i] - half, face.lo[i])
        hi = np.minimum(p[:, i] + half, face.hi[i])
        share *= np.clip((hi - lo) / np.maximum(2 * half, 1e-12), 0.0, 1.0)
    return share
