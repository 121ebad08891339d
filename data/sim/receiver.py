"""A DW1000-like receiver: CIR synthesis, leading-edge first-path detection, range and powers.

The complex baseband CIR is sampled every ``radio.sample_ns`` (1.0016 ns, the DW1000 accumulator)
through a raised-cosine pulse of the channel's 499.2 MHz bandwidth, plus complex white noise.
Units are normalised so that the noise standard deviation of one sample is 1.

First-path detection works as the DW1000's leading-edge detector: the first sample whose magnitude
crosses ``radio.threshold`` noise standard deviations marks the first path; the crossing is located
on an 8x band-limited interpolation of the CIR. A threshold crossing is *early* by an amount that
depends on how far the first path rises above the threshold - this is the received-level-dependent
range bias of the DW1000 - and the receiver corrects it from the measured first-path peak, as DW1000
users do with Decawave's correction table; what remains is the residual of a real receiver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data.sim.channel import WAVELENGTH
from data.sim.materials import C
from data.sim.scenario import Radio

WINDOW = 256  # samples synthesised around the first path
LEAD = 24  # samples of the window before the geometric direct-path delay
CIR_WINDOW = 152  # the paper's CIR length
CIR_PRE = 8  # samples of that window before the first path
FULL_LENGTH = 1016  # the DW1000's accumulator
FULL_OFFSET = 721  # window start within the full accumulator (first path near index 745, as on a DW1000)
_HALF = 12  # pulse support [samples] on each side
_UP = 8  # interpolation factor for the leading edge


def pulse(t_ns: np.ndarray, radio: Radio) -> np.ndarray:
    """Raised-cosine pulse whose spectrum fills the RF bandwidth ``radio.bandwidth_hz`` (peak 1 at t = 0).

    Its baseband spectrum spans +-(1 + beta) / (2 T) = +-B/2, so T = (1 + beta) / B (4 ns for the
    DW1000's 499.2 MHz and beta = 1: a main lobe about three samples wide at half amplitude).
    """
    tp = pulse_period_ns(radio)
    x = np.asarray(t_ns) / tp
    beta = radio.rolloff
    denom = 1.0 - (2.0 * beta * x) ** 2
    singular = np.abs(denom) < 1e-8
    safe = np.where(singular, 1.0, denom)
    p = np.sinc(x) * np.cos(np.pi * beta * x) / safe
    return np.where(singular, np.pi / 4 * np.sinc(1 / (2 * beta)), p)


def pulse_period_ns(radio: Radio) -> float:
    return (1.0 + radio.rolloff) / radio.bandwidth_hz * 1e9


def first_arrival(lengths: np.ndarray, gains: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """Length [m] of each link's first arriving specular path; the geometric distance if none arrives.

    The 802.15.4a model counts the diffuse tail's delays from the first arriving path, so behind a
    metal plate the tail follows the earliest reflection, not the blocked direct path.
    """
    arriving = np.where(gains != 0, lengths, np.inf).min(axis=1)
    return np.where(np.isfinite(arriving), arriving, distance)


@dataclass(frozen=True)
class Receiver:
    radio: Radio

    @property
    def metres_per_sample(self) -> float:
        return C * self.radio.sample_ns * 1e-9

    def noise_amplitude(self, snr_offset_db: float | np.ndarray = 0.0) -> np.ndarray | float:
        """Noise standard deviation in channel-amplitude units (free space at 1 m has amplitude λ/4π)."""
        return WAVELENGTH / (4 * np.pi) / 10 ** ((self.radio.snr_1m_db + snr_offset_db) / 20)

    # -- synthesis -------------------------------------------------------------------------------
    def synthesise(
        self,
        lengths: np.ndarray,
        gains: np.ndarray,
        distance: np.ndarray,
        diffuse: np.ndarray,
        sigma: np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]:
        """CIR windows (M, WINDOW) normalised to unit noise, and each window's start [samples]."""
        m = len(distance)
        mps = self.metres_per_sample
        start = np.floor(distance / mps).astype(np.int64) - LEAD
        u = lengths / mps - start[:, None]  # path positions within the window [samples]
        offsets = np.arange(-_HALF, _HALF + 1)
        h = np.zeros((m, WINDOW), complex)
        for lo in range(0, m, 2048):
            sl = slice(lo, min(m, lo + 2048))
            uu, gg = u[sl], gains[sl]
            idx = np.floor(uu)[..., None].astype(np.int64) + offsets
            w = gg[..., None] * pulse((idx - uu[..., None]) * self.radio.sample_ns, self.radio)
            ok = (idx >= 0) & (idx < WINDOW) & (gg[..., None] != 0)
            rows = np.broadcast_to(np.arange(sl.stop - sl.start)[:, None, None], idx.shape)
            flat = (rows * WINDOW + idx)[ok]
            size = (sl.stop - sl.start) * WINDOW
            h[sl] = (np.bincount(flat, w[ok].real, size) + 1j * np.bincount(flat, w[ok].imag, size)).reshape(-1, WINDOW)
        if diffuse.shape[1]:
            h += self._diffuse(diffuse, first_arrival(lengths, gains, distance) / mps - start)
        h = h / sigma[:, None]
        h += (rng.standard_normal((m, WINDOW)) + 1j * rng.standard_normal((m, WINDOW))) / np.sqrt(2)
        return h, start

    def _diffuse(self, taps: np.ndarray, onset: np.ndarray) -> np.ndarray:
        """The diffuse taps band-limited by the pulse, tap 0 at window position ``onset`` [samples].

        Each tap is a pulse at onset + k; the onset's fractional part is kept, because a tail
        rounded down to the sample grid would start up to a sample (30 cm) before the path it follows.
        """
        m = len(taps)
        whole = np.floor(onset).astype(np.int64)
        frac = onset - whole
        n = taps.shape[1]
        placed = np.zeros((m, WINDOW + 2 * _HALF), complex)  # padded by the pulse's support
        cols = _HALF + whole[:, None] + np.arange(n)
        keep = cols < WINDOW + _HALF
        placed[np.broadcast_to(np.arange(m)[:, None], cols.shape)[keep], cols[keep]] = taps[keep]
        out = np.zeros((m, WINDOW), complex)
        for o in range(-_HALF, _HALF + 1):
            # the pulse of tap j, centred at j + frac, seen at sample j + o
            weight = pulse((o - frac) * self.radio.sample_ns, self.radio)
            out += weight[:, None] * placed[:, _HALF - o : _HALF - o + WINDOW]
        return out

    # -- detection -------------------------------------------------------------------------------
    def _edge_correction(self) -> tuple[np.ndarray, np.ndarray]:
        """Samples from a threshold crossing to the peak of an isolated pulse, vs threshold/peak."""
        first_zero = pulse_period_ns(self.radio) / self.radio.sample_ns  # the pulse's first zero [samples]
        t = np.linspace(-first_zero, 0.0, 2001)  # the monotone leading edge, zero to peak
        return np.abs(pulse(t * self.radio.sample_ns, self.radio)), -t

    def detect(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First-path time of arrival [window samples], first-path peak amplitude, and a found mask."""
        mag = np.abs(h)
        # Two thresholds, as the DW1000's leading-edge detector: a multiple of the noise, and a
        # fraction of the strongest path so that a strong pulse's sidelobes are not taken for a path.
        thr = np.maximum(self.radio.threshold, self.radio.peak_fraction * mag.max(axis=1))
        above = mag > thr[:, None]
        found = above.any(axis=1)
        first = np.argmax(above, axis=1)
        m = len(h)
        # Band-limited (windowed-sinc) interpolation of the complex CIR around the crossing.
        support = np.arange(-14, 19)
        fine = np.arange(-2 * _UP, 6 * _UP) / _UP
        offsets = fine[:, None] - support[None, :]
        kernel = (
            np.sinc(offsets) * np.kaiser(2 * 64 + 1, 6.0)[np.clip(np.round(offsets * 64 / 16).astype(int) + 64, 0, 128)]
        )
        idx = np.clip(first[:, None] + support, 0, h.shape[1] - 1)
        seg = h[np.arange(m)[:, None], idx] @ kernel.T
        fm = np.abs(seg)
        rows = np.arange(m)

        def crossing(level: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """Fine-grid time [window samples] where |h| first rises through ``level``, and its index."""
            k = np.argmax(fm > level[:, None], axis=1)
            k0 = np.maximum(k - 1, 0)
            a0, a1 = fm[rows, k0], fm[rows, k]
            frac = np.where(a1 > a0, (level - a0) / np.maximum(a1 - a0, 1e-12), 0.0)
            return first + fine[k0] + np.clip(frac, 0, 1) / _UP, k

        t1, k1 = crossing(thr)
        # First local maximum after the crossing: the first path's peak.
        after = np.arange(fm.shape[1])[None, :] >= k1[:, None]
        rising = np.diff(fm, axis=1, append=fm[:, -1:]) > 0
        peak = fm[rows, np.argmax(after & ~rising, axis=1)]
        ratio, delta = self._edge_correction()
        order = np.argsort(ratio)

        def delta_of(r: np.ndarray) -> np.ndarray:
            return np.interp(np.clip(r, ratio.min(), 1.0), ratio[order], delta[order])

        return t1 + delta_of(thr / np.maximum(peak, thr)), peak, found
